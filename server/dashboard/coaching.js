// Live coaching figures from labelled markers: pure functions, no DOM, no three.js, so that
// `node --test` checks them on synthetic swimmers with known answers (coaching.test.js).
//
// Conventions: positions in mm, z up (the stream's axis_up "+Z"), times in seconds. A sample is
// {t, p} where p is a Float64Array(3 * nMarkers) in marker-set order with NaN when a marker was
// not seen. `idx` maps label -> marker index (from the session message).
//
// Figures (all null when the markers they need are missing or the window is too short):
//   strokeRate_cpm   stroke cycles per minute: each hand's fore-aft cycle relative to the
//                    shoulders (one cycle = one full revolution of that arm), both hands averaged
//   shoulderRoll / hipRoll  {now_deg, amplitude_deg}: roll of the shoulder line (LSHO-RSHO) and
//                    of the pelvis line (LWAIST-RWAIST, else LHIP-RHIP) about the body's long axis,
//                    positive = left side up; amplitude is half the robust peak-to-peak
//   kickFreq_hz      leg-beat cycles per second (each ankle's vertical cycle, averaged)
//   kickAmp_mm       vertical peak-to-peak of the ankles relative to the pelvis
//   pelvisSpeed_ms   horizontal speed of the pelvis centre, least-squares over the last second
//   heading_deg      swimming direction in the horizontal plane (atan2(y, x) of the long axis)

export const WINDOW_CYCLE_S = 8; // cycle frequencies: a few cycles of a 0.5-1 Hz stroke
export const WINDOW_ROLL_S = 4;
export const WINDOW_SPEED_S = 1;

const UP = [0, 0, 1];

export function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
export function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
export function cross(a, b) {
  return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
}
export function norm(a) { return Math.hypot(a[0], a[1], a[2]); }
export function unit(a) {
  const n = norm(a);
  return n > 1e-9 ? [a[0] / n, a[1] / n, a[2] / n] : null;
}

/** Position of marker i in sample p, or null when missing. */
export function point(p, i) {
  if (i === undefined || i < 0) return null;
  const x = p[3 * i], y = p[3 * i + 1], z = p[3 * i + 2];
  return Number.isFinite(x) && Number.isFinite(y) && Number.isFinite(z) ? [x, y, z] : null;
}

/** Mean of the present markers among `names`, or null if none is present. */
export function centroid(p, idx, names) {
  let s = [0, 0, 0], n = 0;
  for (const name of names) {
    const q = point(p, idx[name]);
    if (q) { s[0] += q[0]; s[1] += q[1]; s[2] += q[2]; n++; }
  }
  return n ? [s[0] / n, s[1] / n, s[2] / n] : null;
}

export function pelvisCentre(p, idx) { return centroid(p, idx, ["SPINE", "LWAIST", "RWAIST"]); }
export function shoulderCentre(p, idx) { return centroid(p, idx, ["LSHO", "RSHO"]); }

/** Body frame {f, l, u}: f the long axis (pelvis -> shoulders), l points to the swimmer's
 * left and is horizontal, u = f x l. Null when the axis is missing or vertical. */
export function bodyFrame(p, idx) {
  const pel = pelvisCentre(p, idx), sho = shoulderCentre(p, idx);
  if (!pel || !sho) return null;
  const f = unit(sub(sho, pel));
  if (!f) return null;
  const l = unit(cross(UP, f));
  if (!l) return null;
  return { f, l, u: cross(f, l) };
}

/** Heading in degrees (atan2 of the long axis' horizontal part), or null. */
export function headingDeg(p, idx) {
  const fr = bodyFrame(p, idx);
  return fr ? (Math.atan2(fr.f[1], fr.f[0]) * 180) / Math.PI : null;
}

/** Roll (deg) of the line right -> left about the long axis; positive = left side up. */
export function rollDeg(left, right, frame) {
  if (!left || !right || !frame) return null;
  const s = sub(left, right);
  return (Math.atan2(dot(s, frame.u), dot(s, frame.l)) * 180) / Math.PI;
}

/** Robust peak-to-peak: 95th minus 5th percentile of the finite values (null if < 3). */
export function peakToPeak(values) {
  const v = values.filter(Number.isFinite).sort((a, b) => a - b);
  if (v.length < 3) return null;
  const q = (f) => v[Math.min(v.length - 1, Math.max(0, Math.round(f * (v.length - 1))))];
  return q(0.95) - q(0.05);
}

/** Cycle frequency (Hz) of an oscillating signal from its upward mean crossings, with
 * hysteresis (a fraction of the signal's std) so noise near the mean is not counted as
 * cycles. Linear trend removed first. Null with fewer than two full cycles. */
export function cycleFrequency(times, values, hysteresis = 0.3) {
  const t = [], x = [];
  for (let i = 0; i < times.length; i++) {
    if (Number.isFinite(values[i]) && Number.isFinite(times[i])) { t.push(times[i]); x.push(values[i]); }
  }
  const n = t.length;
  if (n < 8) return null;
  // Least-squares line through (t, x), removed so drift does not hide crossings.
  let mt = 0, mx = 0;
  for (let i = 0; i < n; i++) { mt += t[i]; mx += x[i]; }
  mt /= n; mx /= n;
  let stt = 0, stx = 0;
  for (let i = 0; i < n; i++) { stt += (t[i] - mt) ** 2; stx += (t[i] - mt) * (x[i] - mx); }
  const slope = stt > 0 ? stx / stt : 0;
  const r = x.map((v, i) => v - mx - slope * (t[i] - mt));
  let sd = 0;
  for (const v of r) sd += v * v;
  sd = Math.sqrt(sd / n);
  if (sd < 1e-9) return null;
  const h = hysteresis * sd;
  const ups = [];
  let armed = false, lastZero = null;
  for (let i = 1; i < n; i++) {
    if (r[i] < -h) armed = true;
    if (r[i - 1] < 0 && r[i] >= 0) {
      const a = r[i - 1], b = r[i];
      lastZero = t[i - 1] + ((t[i] - t[i - 1]) * -a) / (b - a);
    }
    if (armed && r[i] > h && lastZero !== null) {
      ups.push(lastZero);
      armed = false;
    }
  }
  if (ups.length < 3) return null; // two full cycles between three crossings
  return (ups.length - 1) / (ups[ups.length - 1] - ups[0]);
}

/** Horizontal speed (m/s) from least-squares slopes of x and y over time. */
export function horizontalSpeed(times, points) {
  const t = [], xs = [], ys = [];
  for (let i = 0; i < times.length; i++) {
    if (points[i]) { t.push(times[i]); xs.push(points[i][0]); ys.push(points[i][1]); }
  }
  const n = t.length;
  if (n < 3) return null;
  const mt = t.reduce((a, b) => a + b, 0) / n;
  const stt = t.reduce((a, v) => a + (v - mt) ** 2, 0);
  if (stt <= 0) return null;
  const slope = (v) => {
    const m = v.reduce((a, b) => a + b, 0) / n;
    return t.reduce((a, ti, i) => a + (ti - mt) * (v[i] - m), 0) / stt;
  };
  return Math.hypot(slope(xs), slope(ys)) / 1000;
}

function mean(values) {
  const v = values.filter((x) => x !== null && Number.isFinite(x));
  return v.length ? v.reduce((a, b) => a + b, 0) / v.length : null;
}

/** Samples whose time is within `seconds` of the newest one. */
export function lastSeconds(samples, seconds) {
  if (!samples.length) return samples;
  const t0 = samples[samples.length - 1].t - seconds;
  let i = samples.length - 1;
  while (i > 0 && samples[i - 1].t >= t0) i--;
  return samples.slice(i);
}

/** All coaching figures from a time-ordered list of samples (see the header). */
export function coachingFigures(samples, idx) {
  const out = {
    strokeRate_cpm: null, shoulderRoll: null, hipRoll: null,
    kickFreq_hz: null, kickAmp_mm: null, pelvisSpeed_ms: null, heading_deg: null,
  };
  if (!samples.length) return out;
  const last = samples[samples.length - 1];
  out.heading_deg = headingDeg(last.p, idx);

  const cyc = lastSeconds(samples, WINDOW_CYCLE_S);
  const t = cyc.map((s) => s.t);
  const frames = cyc.map((s) => bodyFrame(s.p, idx));

  // Hands: fore-aft position relative to the shoulder centre, along the long axis.
  const handSignal = (name) => cyc.map((s, k) => {
    const h = point(s.p, idx[name]), c = shoulderCentre(s.p, idx), fr = frames[k];
    return h && c && fr ? dot(sub(h, c), fr.f) : NaN;
  });
  const fl = cycleFrequency(t, handSignal("LHAND")), fr = cycleFrequency(t, handSignal("RHAND"));
  const stroke = mean([fl, fr]);
  out.strokeRate_cpm = stroke === null ? null : stroke * 60;

  // Ankles: vertical (body "up") position relative to the pelvis centre.
  const ankleSignal = (name) => cyc.map((s, k) => {
    const a = point(s.p, idx[name]), c = pelvisCentre(s.p, idx), f = frames[k];
    return a && c && f ? dot(sub(a, c), f.u) : NaN;
  });
  const la = ankleSignal("LANKLE"), ra = ankleSignal("RANKLE");
  out.kickFreq_hz = mean([cycleFrequency(t, la), cycleFrequency(t, ra)]);
  const nRoll = lastSeconds(samples, WINDOW_ROLL_S).length;
  out.kickAmp_mm = mean([peakToPeak(la.slice(-nRoll)), peakToPeak(ra.slice(-nRoll))]);

  // Roll of the shoulder and pelvis lines over the roll window.
  const rollSeries = (leftNames, rightNames) => {
    const w = cyc.slice(-nRoll), fw = frames.slice(-nRoll);
    return w.map((s, k) => {
      for (let j = 0; j < leftNames.length; j++) {
        const r = rollDeg(point(s.p, idx[leftNames[j]]), point(s.p, idx[rightNames[j]]), fw[k]);
        if (r !== null) return r;
      }
      return NaN;
    });
  };
  const summary = (series) => {
    const now = series.length ? series[series.length - 1] : NaN;
    const p2p = peakToPeak(series);
    return p2p === null ? null : { now_deg: Number.isFinite(now) ? now : null, amplitude_deg: p2p / 2 };
  };
  out.shoulderRoll = summary(rollSeries(["LSHO"], ["RSHO"]));
  out.hipRoll = summary(rollSeries(["LWAIST", "LHIP"], ["RWAIST", "RHIP"]));

  const sp = lastSeconds(samples, WINDOW_SPEED_S);
  out.pelvisSpeed_ms = horizontalSpeed(sp.map((s) => s.t), sp.map((s) => pelvisCentre(s.p, idx)));
  return out;
}
