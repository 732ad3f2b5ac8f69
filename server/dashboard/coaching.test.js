// `node --test` (node 20): the coaching figures on synthetic swimmers with known answers.
import { test } from "node:test";
import assert from "node:assert/strict";
import {
  coachingFigures, cycleFrequency, peakToPeak, horizontalSpeed, rollDeg, bodyFrame, lastSeconds,
} from "./coaching.js";

const LABELS = ("LHEAD RHEAD LSHO RSHO CHST STOM SPINE LWAIST RWAIST LHIP RHIP LKNEE RKNEE " +
  "LCALF RCALF LANKLE RANKLE LELBOW RELBOW LHAND RHAND").split(" ");
const IDX = Object.fromEntries(LABELS.map((n, i) => [n, i]));

// Seeded noise so the test is deterministic.
function rng(seed) {
  let s = seed >>> 0;
  return () => ((s = (s * 1664525 + 1013904223) >>> 0) / 2 ** 32 - 0.5);
}

/** A prone swimmer moving along `headingDeg` at `speed` m/s; body-local (f, l, u) positions
 * rotated into the world. Shoulders and hips roll about the long axis at the stroke frequency. */
function swimmer({ seconds = 10, rate = 100, stroke = 0.8, kick = 2.4, shoulderRoll = 40,
  hipRoll = 25, kickAmp = 150, speed = 1.5, headingDeg = 30, noise = 1, missing = [] } = {}) {
  const h = (headingDeg * Math.PI) / 180;
  const f = [Math.cos(h), Math.sin(h), 0], l = [-Math.sin(h), Math.cos(h), 0], u = [0, 0, 1];
  const rand = rng(7);
  const samples = [];
  for (let k = 0; k < seconds * rate; k++) {
    const t = k / rate;
    const ws = 2 * Math.PI * stroke * t, wk = 2 * Math.PI * kick * t;
    const rs = (shoulderRoll * Math.PI / 180) * Math.sin(ws), rh = (hipRoll * Math.PI / 180) * Math.sin(ws);
    const roll = (a, [pf, pl, pu]) => [pf, pl * Math.cos(a) - pu * Math.sin(a), pl * Math.sin(a) + pu * Math.cos(a)];
    const local = {
      LSHO: roll(rs, [500, 195, 0]), RSHO: roll(rs, [500, -195, 0]),
      CHST: roll(rs, [400, 0, -100]), LHEAD: [750, 68, 0], RHEAD: [750, -68, 0],
      SPINE: roll(rh, [0, 0, 100]), LWAIST: roll(rh, [0, 150, 0]), RWAIST: roll(rh, [0, -150, 0]),
      LHIP: roll(rh, [-60, 172, 0]), RHIP: roll(rh, [-60, -172, 0]),
      LANKLE: [-900, 120, kickAmp * Math.sin(wk)], RANKLE: [-900, -120, kickAmp * Math.sin(wk + Math.PI)],
      LHAND: [500 + 600 * Math.sin(ws), 300, -300 * Math.cos(ws)],
      RHAND: [500 + 600 * Math.sin(ws + Math.PI), -300, -300 * Math.cos(ws + Math.PI)],
    };
    const p = new Float64Array(3 * LABELS.length).fill(NaN);
    const base = speed * 1000 * t;
    for (const [name, [a, b, c]] of Object.entries(local)) {
      if (missing.includes(name)) continue;
      const i = IDX[name];
      for (let d = 0; d < 3; d++) {
        p[3 * i + d] = (base + a) * f[d] + b * l[d] + (c + 1000) * u[d] + noise * rand();
      }
    }
    samples.push({ t, p });
  }
  return samples;
}

const close = (actual, expected, tol, what) =>
  assert.ok(actual !== null && Math.abs(actual - expected) <= tol, `${what}: ${actual} vs ${expected} ±${tol}`);

test("figures of a synthetic front-crawl swimmer", () => {
  const fig = coachingFigures(swimmer(), IDX);
  close(fig.strokeRate_cpm, 48, 2, "stroke rate");
  close(fig.kickFreq_hz, 2.4, 0.1, "kick frequency");
  close(fig.kickAmp_mm, 300, 15, "kick amplitude (peak-to-peak)");
  close(fig.shoulderRoll.amplitude_deg, 40, 3, "shoulder roll");
  close(fig.hipRoll.amplitude_deg, 25, 3, "hip roll");
  close(fig.pelvisSpeed_ms, 1.5, 0.05, "pelvis speed");
  close(fig.heading_deg, 30, 5, "heading");
});

test("a different swimmer gives different figures (nothing hard-coded)", () => {
  const fig = coachingFigures(swimmer({ stroke: 0.55, kick: 1.6, shoulderRoll: 55, hipRoll: 10,
    speed: 0.9, headingDeg: -120, kickAmp: 80 }), IDX);
  close(fig.strokeRate_cpm, 33, 2, "stroke rate");
  close(fig.kickFreq_hz, 1.6, 0.1, "kick frequency");
  close(fig.kickAmp_mm, 160, 10, "kick amplitude");
  close(fig.shoulderRoll.amplitude_deg, 55, 4, "shoulder roll");
  close(fig.hipRoll.amplitude_deg, 10, 2, "hip roll");
  close(fig.pelvisSpeed_ms, 0.9, 0.05, "pelvis speed");
  close(fig.heading_deg, -120, 5, "heading");
});

test("missing markers give null figures, not wrong ones", () => {
  const fig = coachingFigures(swimmer({ missing: ["LHAND", "RHAND", "LANKLE", "RANKLE"] }), IDX);
  assert.equal(fig.strokeRate_cpm, null);
  assert.equal(fig.kickFreq_hz, null);
  assert.equal(fig.kickAmp_mm, null);
  assert.ok(fig.pelvisSpeed_ms !== null);
  const none = coachingFigures([], IDX);
  assert.deepEqual(Object.values(none).filter((v) => v !== null), []);
});

test("hip roll falls back to the hip markers when the waist markers are missing", () => {
  const fig = coachingFigures(swimmer({ missing: ["LWAIST", "RWAIST"] }), IDX);
  close(fig.hipRoll.amplitude_deg, 25, 4, "hip roll from LHIP/RHIP");
});

test("cycleFrequency: sine with noise and drift; too short is null", () => {
  const t = Array.from({ length: 1000 }, (_, i) => i / 100);
  const rand = rng(3);
  const x = t.map((s) => 50 * Math.sin(2 * Math.PI * 1.25 * s) + 30 * s + 5 * rand());
  close(cycleFrequency(t, x), 1.25, 0.03, "frequency");
  assert.equal(cycleFrequency(t.slice(0, 100), x.slice(0, 100)), null); // 1.25 cycles only
  assert.equal(cycleFrequency(t, t.map(() => 3)), null); // flat
});

test("peakToPeak, horizontalSpeed, rollDeg basics", () => {
  assert.equal(peakToPeak([1, 2]), null);
  close(peakToPeak(Array.from({ length: 101 }, (_, i) => i)), 90, 1e-9, "5-95 percentile range");
  const t = [0, 0.5, 1];
  close(horizontalSpeed(t, [[0, 0, 0], [300, 400, 9], [600, 800, 0]]), 1.0, 1e-9, "3-4-5 speed");
  assert.equal(horizontalSpeed(t, [null, null, null]), null);
  const fr = { f: [1, 0, 0], l: [0, 1, 0], u: [0, 0, 1] };
  close(rollDeg([0, 100, 100], [0, -100, -100], fr), 45, 1e-9, "left side up = +45");
  assert.equal(rollDeg(null, [0, 0, 0], fr), null);
  assert.equal(bodyFrame(new Float64Array(63).fill(NaN), IDX), null);
  const s = [0, 1, 2, 3, 4, 5].map((t) => ({ t }));
  assert.deepEqual(lastSeconds(s, 2).map((x) => x.t), [3, 4, 5]);
});
