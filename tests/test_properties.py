"""Property-based: whatever a caller passes, `Plant`, `BatchPlant`, `Params` and the model functions
return a finite result or raise a ValueError naming an argument of the call (MemoryError allowed),
and a refused call leaves the object as it was."""

import math

import numpy as np
import pytest
import rotpen

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

P = rotpen.Params.paper()
SETTINGS = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow],
                    derandomize=True)

# Scalars a caller might pass by mistake, and the edges of the valid ones.
floats = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from(
    [0.0, -0.0, 1e-3, 0.1, 1.0, 6.0, 1e4, 1e6, 1e300, 5e-324, 2.2e-308])
junk = st.sampled_from(["1", "", b"\x05", True, False, None, 1j, np.complex128(1 + 1j), np.bool_(True), object(),
                        [1.0], (), {}, np.array([1.0, 2.0]), float("nan")])
ints = st.integers(min_value=-(2**70), max_value=2**70) | st.sampled_from([0, 1, 2, 3, 10_000, 10_001])
scalars = floats | junk | ints | st.sampled_from([np.float32(0.5), np.int64(2), np.array(0.25)])
dts = st.sampled_from([1e-3, 5e-4, 1e-2, 0.1, 0.3, 10.0]) | scalars


def arrays(shape):
    """Arrays of the right shape with awkward values and dtypes, and things that are not arrays."""
    n = int(np.prod(shape))
    values = st.lists(floats | st.sampled_from([0.0, 0.5, -2.0, 3.0]), min_size=n, max_size=n)
    good = values.map(lambda v: np.array(v, dtype=float).reshape(shape))
    typed = st.tuples(values, st.sampled_from(["float32", "int64", "complex128", "bool", "U3", "S3", "O"])).map(
        lambda t: np.array([x if abs(x) < 1e9 else 0.0 for x in t[0]]).reshape(shape).astype(t[1]))
    wrong_shape = st.sampled_from([np.zeros(0), np.zeros((2, 3, 1)), np.zeros(7), np.zeros((1,) * 3)])
    as_list = good.map(lambda a: a.tolist())
    return good | typed | wrong_shape | as_list | junk | scalars


def finite(result) -> bool:
    if isinstance(result, tuple):
        return all(finite(r) for r in result)
    if isinstance(result, (float, int)):
        return math.isfinite(result)
    return bool(np.all(np.isfinite(np.asarray(result, dtype=float))))


def expect(call, names, before, after):
    """`call()` is finite or a ValueError naming one of `names`; on error the object is unchanged."""
    try:
        result = call()
    except MemoryError:
        assert after() == before
        return None
    except ValueError as e:
        msg = str(e)
        assert any(name in msg for name in names), f"{msg!r} names none of {names}"
        assert after() == before, msg
        return None
    assert finite(result), result
    return result


def snapshot(obj):
    return (obj.t, tuple(np.asarray(obj.state).ravel().tolist()))


@SETTINGS
@given(x0=arrays((4,)), substeps=scalars | st.integers(1, 4), saturate=junk | st.booleans())
def test_plant_construction(x0, substeps, saturate):
    expect(lambda: rotpen.Plant(P, x0, substeps=substeps, saturate=saturate).state,
           ["x0", "substeps", "saturate"], None, lambda: None)


@SETTINGS
@given(u=scalars, dt=dts, us=arrays((5,)), x=arrays((4,)), substeps=st.integers(1, 3))
def test_plant_calls(u, dt, us, x, substeps):
    p = rotpen.Plant(P, [0.0, 0.1, 0.0, 0.0], substeps=substeps)
    before = snapshot(p)
    expect(lambda: p.step(u, dt), ["u", "dt", "substeps"], before, lambda: snapshot(p))
    before = snapshot(p)
    expect(lambda: p.run(us, dt), ["u", "dt", "substeps"], before, lambda: snapshot(p))
    before = snapshot(p)

    def set_state():
        p.state = x
        return p.state
    expect(set_state, ["state"], before, lambda: snapshot(p))
    before = snapshot(p)
    expect(lambda: (p.reset(x), p.state)[1], ["x0"], before, lambda: snapshot(p))
    assert finite(p.energy())


@SETTINGS
@given(n=st.integers(1, 9), x0=arrays((3, 4)), substeps=scalars | st.integers(1, 3),
       threads=st.sampled_from([None, 1, 2]) | scalars, exact=junk | st.booleans(),
       kernel=st.sampled_from([None, "exact", "x4", "x8", "avx2", "avx512", "sse", 3]))
def test_batchplant_construction(n, x0, substeps, threads, exact, kernel):
    expect(lambda: rotpen.BatchPlant(P, x0, substeps=substeps, threads=threads, exact=exact, kernel=kernel).state,
           ["x0", "substeps", "threads", "exact", "kernel"], None, lambda: None)


@SETTINGS
@given(u=arrays((3,)), U=arrays((2, 3)), dt=dts, record=junk | st.booleans(), x=arrays((3, 4)),
       out=st.sampled_from([None, "fresh", "wrong"]), kernel=st.sampled_from(["exact", None]))
def test_batchplant_calls(u, U, dt, record, x, out, kernel):
    b = rotpen.BatchPlant(P, np.tile([0.0, 0.1, 0.0, 0.0], (3, 1)), kernel=kernel)
    outs = {None: None, "fresh": np.empty((3, 4)), "wrong": np.empty((4, 3))}
    before = snapshot(b)
    expect(lambda: b.step(u, dt, out=outs[out]), ["u", "dt", "out", "substeps"], before, lambda: snapshot(b))
    before = snapshot(b)
    expect(lambda: b.run(U, dt, record=record), ["u", "dt", "record", "substeps"], before, lambda: snapshot(b))
    before = snapshot(b)
    expect(lambda: (b.reset(x), b.state)[1], ["x0"], before, lambda: snapshot(b))


names = st.sampled_from(rotpen.PARAM_NAMES)


@SETTINGS
@given(changes=st.dictionaries(names, scalars, min_size=1, max_size=3), x=arrays((4,)), u=scalars)
def test_params_and_model_functions(changes, x, u):
    values = expect(lambda: P.replace(**changes).values, list(changes), None, lambda: None)
    assert P == rotpen.Params.paper()  # replace never changes the original
    if values is None:
        return
    q = rotpen.Params.from_values(values)
    assert eval(repr(q), {"Params": rotpen.Params}) == q
    for fn in (lambda: rotpen.derivatives(q, x, u), lambda: rotpen.jacobians(q, x, u)):
        expect(fn, ["x", "u"], None, lambda: None)
    expect(lambda: rotpen.energy(q, x), ["x"], None, lambda: None)
    expect(lambda: rotpen.Plant(q, x).run(np.ones(3), 1e-3), ["x0", "dt"], None, lambda: None)
