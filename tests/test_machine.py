"""The reference loops that make timings from two machines comparable."""

from __future__ import annotations

from qtm_live.machine import Reference, cpu_model, machine, measure


def test_measure_gives_both_loops_and_the_machine():
    ref = measure(repeats=3)
    assert ref.python_us > 0 and ref.numpy_us > 0 and ref.repeats == 3
    assert ref.cores >= 1 and ref.cpu == cpu_model()
    line = ref.line()
    assert "sum(range(1000))" in line and ref.cpu in line


def test_a_timing_is_printed_as_multiples_of_each_loop():
    ref = Reference(python_us=25.0, numpy_us=100.0, repeats=9, cpu="X", cores=2, load_average=None)
    assert ref.rel(2.5) == "100 py, 25 np"
    assert ref.ms_rel(2.5) == "2.50 ms = 100 py, 25 np"
    assert ref.rel(0.2) == "8.0 py, 2.0 np"
    assert ref.rel(0.012) == "0.48 py, 0.12 np"
    assert ref.as_dict()["python_us"] == 25.0


def test_machine_names_cpu_and_cores():
    m = machine()
    assert m["cpu"] and m["cpus"] >= 1 and m["python"]
