"""Allocations sized by the caller are fallible: under a memory limit, Plant.run and BatchPlant raise
MemoryError (and the process lives on) instead of aborting with "memory allocation failed"."""

import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS and /proc are Linux's")

PRELUDE = """
import resource, numpy as np, rotpen
P = rotpen.Params.paper()
def vm():
    with open("/proc/self/status") as f:
        return next(int(l.split()[1]) * 1024 for l in f if l.startswith("VmSize:"))
def limit(extra):
    resource.setrlimit(resource.RLIMIT_AS, (vm() + extra, resource.RLIM_INFINITY))
def expect_memory_error(call):
    try:
        call()
    except MemoryError as e:
        print("MemoryError:", e)
        return
    raise AssertionError("no MemoryError")
"""


def run_limited(body: str) -> str:
    code = PRELUDE + textwrap.dedent(body) + "\nprint('survived')\n"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "survived" in r.stdout, (r.returncode, r.stdout, r.stderr[-2000:])
    assert "memory allocation" not in r.stderr
    return r.stdout


def test_plant_run_of_a_huge_broadcast_input():
    out = run_limited("""
        limit(512 * 2**20)
        p = rotpen.Plant(P, [0, 0.1, 0, 0])
        for dtype in ("float64", "float32"):
            expect_memory_error(lambda: p.run(np.broadcast_to(np.zeros((), dtype), 2**33), 1e-3))
        # Large but within reach of neither the trajectory nor the converted copy.
        expect_memory_error(lambda: p.run(np.zeros(2**26, np.float32)[::1], 1e-3))
        assert p.t == 0 and p.state[1] == 0.1
        assert p.run(np.zeros(1000), 1e-3).shape == (1000, 4)   # and it still works
    """)
    assert out.count("MemoryError") == 3


@pytest.mark.parametrize("extra_mib", [300, 1100, 2400])
def test_batchplant_with_a_huge_x0(extra_mib):
    # x0 is 960 MB; the limits fall before x0 exists, at the batch's first copy, and at its second.
    run_limited(f"""
        limit({extra_mib} * 2**20)
        def build():
            x0 = np.zeros((3 * 10**7, 4))
            return rotpen.BatchPlant(P, x0, threads=1)
        expect_memory_error(build)
        b = rotpen.BatchPlant(P, np.zeros((10, 4)), threads=1)
        assert b.run(np.zeros((5, 10)), 1e-3).shape == (5, 10, 4)
    """)


@pytest.mark.parametrize("extra_mib", [50, 100, 170])
def test_batchplant_with_a_huge_params_array(extra_mib):
    # 2e6 (N, 18) rows (288 MB) and x0 (64 MB) exist; the batch then needs two state copies
    # (64 MB each) and 128 MB of constants: the limits fall at each of the three.
    run_limited(f"""
        n = 2 * 10**6
        rows = np.empty((n, len(P.values))); rows[:] = P.values
        x0 = np.zeros((n, 4))
        limit({extra_mib} * 2**20)
        expect_memory_error(lambda: rotpen.BatchPlant(rows, x0, threads=1))
    """)


def test_batchplant_recording_too_large():
    run_limited("""
        u = np.zeros((20_000, 1000))                  # 160 MB; recording it takes 640 MB
        limit(400 * 2**20)
        b = rotpen.BatchPlant(P, np.zeros((1000, 4)), threads=1)
        expect_memory_error(lambda: b.run(u, 1e-3))
        expect_memory_error(lambda: b.run(np.broadcast_to(0.0, (10**6, 1000)), 1e-3))
        assert b.t == 0
        assert b.run(u[:100], 1e-3, record=False).shape == (1000, 4)
    """)
