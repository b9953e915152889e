"""Misuse of the FMU C API through ctypes, each case in its own subprocess so a crash is caught.

Run as a script (``python test_fmu_misuse.py LIBRARY GUID CASE``) this file is the child:
it loads the shared library, runs one case and exits 0 only if every call returned the
expected status. The pytest side builds the FMUs and runs every case.

Signatures come from fmpy's own declarations of the FMI 2.0 / 3.0 functions, so the calls
use exactly the standard C types.
"""

from __future__ import annotations

import ctypes as ct
import shutil
import struct
import subprocess
import sys
import types
import typing
from pathlib import Path

OK, WARNING, DISCARD, ERROR, FATAL = range(5)


# ---------------------------------------------------------------- child side


def _signatures(prefix: str) -> dict[str, tuple[list, object]]:
    if prefix == "fmi2":
        from fmpy import fmi2 as m

        classes = [m.FMU2Model, m.FMU2Slave]
    else:
        from fmpy import fmi3 as m

        classes = [m.FMU3Model, m.FMU3Slave, m.FMU3ScheduledExecution]
    out = {}
    for cls in classes:
        for name in dir(cls):
            if name.startswith(prefix) and name not in out:
                hints = typing.get_type_hints(getattr(cls, name))
                ret = hints.pop("return", None)
                args = []
                for t in hints.values():
                    if isinstance(t, types.UnionType) or typing.get_origin(t) is typing.Union:
                        t = typing.get_args(t)[0]
                    args.append(t)
                out[name] = (args, ret)
    return out


class Child:
    def __init__(self, lib_path: str, guid: str, prefix: str):
        self.lib = ct.CDLL(lib_path)
        self.guid = guid.encode()
        self.prefix = prefix
        self.sigs = _signatures(prefix)
        self.failures: list[str] = []
        self.messages: list[tuple[int, str, str]] = []
        # Called from the logger callback after a message is stored (the thread tests use it
        # to act while the FMU is inside a call).
        self.on_message: typing.Callable[[int, str, str], None] | None = None
        for name, (args, ret) in self.sigs.items():
            f = getattr(self.lib, name)  # AttributeError: a function is not exported
            f.argtypes = args
            f.restype = {int: ct.c_int, type(None): None, bytes: ct.c_char_p}.get(ret, ret)
        if prefix == "fmi2":
            from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

            def log2(env, name, status, category, message):
                self.messages.append((status, category.decode(), message.decode()))
                if self.on_message:
                    self.on_message(*self.messages[-1])

            self._logger = fmi2CallbackLoggerTYPE(log2)
            self.callbacks = fmi2CallbackFunctions()
            self.callbacks.logger = self._logger
            self.no_logger = fmi2CallbackFunctions()
        else:
            from fmpy.fmi3 import fmi3LogMessageCallback

            def log3(env, status, category, message):
                self.messages.append((status, category.decode(), message.decode()))
                if self.on_message:
                    self.on_message(*self.messages[-1])

            self._logger = fmi3LogMessageCallback(log3)

    def f(self, name):
        return getattr(self.lib, name)

    def check(self, cond: bool, what: str) -> None:
        if not cond:
            self.failures.append(what)

    def expect(self, status: int, expected: int | tuple[int, ...], what: str) -> None:
        exp = expected if isinstance(expected, tuple) else (expected,)
        self.check(status in exp, f"{what}: status {status}, expected {exp}")

    def logged(self, text: str) -> bool:
        return any(text in m for _, _, m in self.messages)

    # -- instances
    def new(self, kind: str, guid: bytes | None = None, name: bytes | None = b"inst", logger: bool = True):
        guid = self.guid if guid is None else guid
        if self.prefix == "fmi2":
            cb = ct.byref(self.callbacks if logger else self.no_logger)
            return self.f("fmi2Instantiate")(name, 0 if kind == "me" else 1, guid, b"", cb, 0, 0)
        log = self._logger if logger else type(self._logger)()
        if kind == "me":
            return self.f("fmi3InstantiateModelExchange")(name, guid, b"", False, False, None, log)
        null_update = ct.cast(None, self.sigs["fmi3InstantiateCoSimulation"][0][11])
        return self.f("fmi3InstantiateCoSimulation")(
            name, guid, b"", False, False, False, False, None, 0, None, log, null_update
        )

    def free(self, c) -> None:
        self.f(f"{self.prefix}FreeInstance")(c)


def vrs(*v):
    return (ct.c_uint * len(v))(*v)


def doubles(*v):
    return (ct.c_double * len(v))(*v)


# RotpenPlant: V_m; theta, alpha; the states; their derivatives; the physical parameters (12-29) and
# x0 (30-33); then substeps and saturate (fmu/README.md).
VR_V_M, VR_THETA, VR_STATE, VR_SUBSTEPS, VR_SATURATE = 1, 2, 4, 34, 35
# ... then sensor.noise_std[1], [2], sensor.quantization, sensor.seed and noise_period.
VR_NOISE, VR_SEED, VR_NOISE_PERIOD = 36, 39, 40


def drive2(h: Child, kind: str, state: str):
    """A fresh FMI 2 instance in `state`: inst, init, event, cont, step, failed, term."""
    c = h.new(kind)
    f = h.f
    if state == "inst":
        return c
    h.expect(f("fmi2SetupExperiment")(c, 0, 0.0, 0.0, 0, 0.0), OK, "setup")
    h.expect(f("fmi2EnterInitializationMode")(c), OK, "enter init")
    if state == "init":
        return c
    h.expect(f("fmi2ExitInitializationMode")(c), OK, "exit init")
    if state in ("event", "step"):
        return c
    if state == "cont":
        from fmpy.fmi2 import fmi2EventInfo

        info = fmi2EventInfo()
        h.expect(f("fmi2NewDiscreteStates")(c, ct.byref(info)), OK, "new discrete states")
        h.expect(f("fmi2EnterContinuousTimeMode")(c), OK, "enter continuous")
        return c
    if state == "failed":
        h.expect(f("fmi2SetReal")(c, vrs(VR_V_M), 1, doubles(1e300)), OK, "huge input")
        h.expect(f("fmi2DoStep")(c, 0.0, 0.01, 1), DISCARD, "diverging step")
        return c
    assert state == "term"
    h.expect(f("fmi2Terminate")(c), OK, "terminate")
    return c


def drive3(h: Child, kind: str, state: str):
    c = h.new(kind)
    f = h.f
    if state == "inst":
        return c
    h.expect(f("fmi3EnterInitializationMode")(c, False, 0.0, 0.0, False, 0.0), OK, "enter init")
    if state == "init":
        return c
    h.expect(f("fmi3ExitInitializationMode")(c), OK, "exit init")
    if state in ("event", "step"):
        return c
    if state == "cont":
        h.expect(_update3(h, c), OK, "update discrete")
        h.expect(f("fmi3EnterContinuousTimeMode")(c), OK, "enter continuous")
        return c
    assert state == "term"
    h.expect(f("fmi3Terminate")(c), OK, "terminate")
    return c


def _update3(h, c):
    b = [ct.c_bool() for _ in range(5)]
    t = ct.c_double()
    return h.f("fmi3UpdateDiscreteStates")(c, *[ct.byref(x) for x in b], ct.byref(t))


# Calls with valid arguments and the states the standard allows them in.
def calls2():
    from fmpy.fmi2 import fmi2EventInfo

    b = ct.c_int()
    x = doubles(0, 0, 0, 0)
    info = fmi2EventInfo()
    r = ct.c_double()
    i = ct.c_int()
    every = {"inst", "init", "event", "cont", "step", "failed", "term"}
    return [
        ("fmi2SetDebugLogging", lambda c: (c, 1, 0, None), every),
        ("fmi2SetupExperiment", lambda c: (c, 0, 0.0, 0.0, 0, 0.0), {"inst"}),
        ("fmi2EnterInitializationMode", lambda c: (c,), {"inst"}),
        ("fmi2ExitInitializationMode", lambda c: (c,), {"init"}),
        ("fmi2Terminate", lambda c: (c,), {"event", "cont", "step", "failed"}),
        ("fmi2GetReal", lambda c: (c, vrs(VR_THETA), 1, x), {"init", "event", "cont", "step", "failed", "term"}),
        (
            "fmi2GetInteger",
            lambda c: (c, vrs(VR_SUBSTEPS), 1, ct.byref(i)),
            {"init", "event", "cont", "step", "failed", "term"},
        ),
        (
            "fmi2GetBoolean",
            lambda c: (c, vrs(VR_SATURATE), 1, ct.byref(b)),
            {"init", "event", "cont", "step", "failed", "term"},
        ),
        ("fmi2SetReal", lambda c: (c, vrs(VR_V_M), 1, doubles(0.5)), {"inst", "init", "event", "cont", "step"}),
        ("fmi2SetInteger", lambda c: (c, vrs(VR_SUBSTEPS), 1, (ct.c_int * 1)(2)), {"inst", "init"}),
        ("fmi2SetBoolean", lambda c: (c, vrs(VR_SATURATE), 1, (ct.c_int * 1)(1)), {"inst", "init"}),
        ("fmi2EnterEventMode", lambda c: (c,), {"event", "cont"}),
        ("fmi2NewDiscreteStates", lambda c: (c, ct.byref(info)), {"event"}),
        ("fmi2EnterContinuousTimeMode", lambda c: (c,), {"event"}),
        ("fmi2CompletedIntegratorStep", lambda c: (c, 1, ct.byref(b), ct.byref(i)), {"cont"}),
        ("fmi2SetTime", lambda c: (c, 0.0), {"event", "cont"}),
        ("fmi2SetContinuousStates", lambda c: (c, x, 4), {"cont"}),
        ("fmi2GetDerivatives", lambda c: (c, x, 4), {"init", "event", "cont", "term"}),
        ("fmi2GetEventIndicators", lambda c: (c, None, 0), {"init", "event", "cont", "term"}),
        ("fmi2GetContinuousStates", lambda c: (c, x, 4), {"init", "event", "cont", "term"}),
        ("fmi2GetNominalsOfContinuousStates", lambda c: (c, x, 4), {"inst", "init", "event", "cont", "term"}),
        ("fmi2DoStep", lambda c: (c, 0.0, 0.001, 1), {"step"}),
        ("fmi2CancelStep", lambda c: (c,), set()),
        ("fmi2GetRealStatus", lambda c: (c, 2, ct.byref(r)), {"step", "failed", "term"}),
        ("fmi2GetBooleanStatus", lambda c: (c, 3, ct.byref(b)), {"step", "failed", "term"}),
        ("fmi2GetStatus", lambda c: (c, 0, ct.byref(i)), {"step", "failed", "term"}),
    ]


def calls3():
    bb = [ct.c_bool() for _ in range(4)]
    x = doubles(0, 0, 0, 0)
    t = ct.c_double()
    n = ct.c_size_t()
    i = (ct.c_int32 * 1)()
    every = {"inst", "init", "event", "cont", "step", "term"}
    get = {"init", "event", "cont", "step", "term"}
    return [
        ("fmi3SetDebugLogging", lambda c: (c, True, 0, None), every),
        ("fmi3EnterInitializationMode", lambda c: (c, False, 0.0, 0.0, False, 0.0), {"inst"}),
        ("fmi3ExitInitializationMode", lambda c: (c,), {"init"}),
        ("fmi3EnterEventMode", lambda c: (c,), {"cont"}),  # not again in Event Mode
        ("fmi3Terminate", lambda c: (c,), {"event", "cont", "step"}),
        ("fmi3GetFloat64", lambda c: (c, vrs(VR_THETA), 1, x, 1), get),
        ("fmi3GetInt32", lambda c: (c, vrs(VR_SUBSTEPS), 1, i, 1), get),
        ("fmi3SetFloat64", lambda c: (c, vrs(VR_V_M), 1, doubles(0.5), 1), {"inst", "init", "event", "cont", "step"}),
        ("fmi3SetInt32", lambda c: (c, vrs(VR_SUBSTEPS), 1, (ct.c_int32 * 1)(2), 1), {"inst", "init"}),
        (
            "fmi3UpdateDiscreteStates",
            lambda c: (c, *[ct.byref(v) for v in bb], ct.byref(bb[0]), ct.byref(t)),
            {"event"},
        ),
        ("fmi3EnterContinuousTimeMode", lambda c: (c,), {"event"}),
        ("fmi3CompletedIntegratorStep", lambda c: (c, True, ct.byref(bb[0]), ct.byref(bb[1])), {"cont"}),
        ("fmi3SetTime", lambda c: (c, 0.0), {"cont"}),
        ("fmi3SetContinuousStates", lambda c: (c, x, 4), {"cont"}),
        ("fmi3GetContinuousStateDerivatives", lambda c: (c, x, 4), {"init", "event", "cont", "term"}),
        ("fmi3GetContinuousStates", lambda c: (c, x, 4), {"init", "event", "cont", "term"}),
        ("fmi3GetNominalsOfContinuousStates", lambda c: (c, x, 4), {"init", "event", "cont", "term"}),
        ("fmi3GetNumberOfContinuousStates", lambda c: (c, ct.byref(n)), {"inst", "event"}),
        ("fmi3EnterStepMode", lambda c: (c,), set()),
        ("fmi3DoStep", lambda c: (c, 0.0, 0.001, True, None, None, None, ct.byref(t)), {"step"}),
        ("fmi3EnterConfigurationMode", lambda c: (c,), set()),
        ("fmi3ExitConfigurationMode", lambda c: (c,), set()),
        ("fmi3ActivateModelPartition", lambda c: (c, 0, 0.0), set()),
        ("fmi3GetOutputDerivatives", lambda c: (c, vrs(VR_THETA), 1, (ct.c_int32 * 1)(1), x, 1), set()),
    ]


ME_ONLY = {
    "EnterEventMode",
    "NewDiscreteStates",
    "EnterContinuousTimeMode",
    "CompletedIntegratorStep",
    "SetTime",
    "SetContinuousStates",
    "GetDerivatives",
    "GetEventIndicators",
    "GetContinuousStates",
    "GetNominalsOfContinuousStates",
    "GetContinuousStateDerivatives",
    "GetNumberOfContinuousStates",
    "UpdateDiscreteStates",
}
CS_ONLY = {
    "DoStep",
    "CancelStep",
    "GetRealStatus",
    "GetBooleanStatus",
    "GetStatus",
    "EnterStepMode",
    "GetOutputDerivatives",
}


def case_wrong_states(h: Child) -> None:
    v2 = h.prefix == "fmi2"
    drive = drive2 if v2 else drive3
    table = calls2() if v2 else calls3()
    for kind, states in (
        ("me", ["inst", "init", "event", "cont", "term"]),
        ("cs", ["inst", "init", "step", "term"] + (["failed"] if v2 else [])),
    ):
        for name, args, allowed in table:
            base = name[4:]
            wrong_interface = (kind == "cs" and base in ME_ONLY) or (kind == "me" and base in CS_ONLY)
            for state in states:
                c = drive(h, kind, state)
                before = len(h.messages)
                status = h.f(name)(*args(c))
                ok = state in allowed and not wrong_interface
                h.expect(status, OK if ok else ERROR, f"{name} in {kind}/{state}")
                if not ok:
                    h.check(any(name in m for _, _, m in h.messages[before:]), f"{name} in {kind}/{state}: no log")
                h.free(c)


def case_null_arguments(h: Child) -> None:
    """Every function with a NULL instance and NULL/zero arguments: an error, never a crash."""
    for name, (args, _ret) in h.sigs.items():
        if "Instantiate" in name or "GetVersion" in name or "GetTypesPlatform" in name:
            continue
        zeros = [None if a not in (ct.c_double, ct.c_int, ct.c_uint, ct.c_size_t, ct.c_bool) else a(0) for a in args]
        status = h.f(name)(*zeros)
        if "FreeInstance" not in name:
            h.expect(status, ERROR, f"{name}(NULL, ...)")
    # A foreign pointer (zeroed memory) as instance.
    junk = ct.create_string_buffer(256)
    h.expect(h.f(f"{h.prefix}Terminate")(ct.cast(junk, ct.c_void_p)), ERROR, "foreign instance pointer")
    h.f(f"{h.prefix}FreeInstance")(ct.cast(junk, ct.c_void_p))
    # NULL arrays with non-zero lengths on a live instance, in every interface type.
    for kind in ("me", "cs"):
        c = (drive2 if h.prefix == "fmi2" else drive3)(h, kind, "init")
        get = h.f("fmi2GetReal" if h.prefix == "fmi2" else "fmi3GetFloat64")
        extra = () if h.prefix == "fmi2" else (1,)
        h.expect(get(c, None, 1, doubles(0), *extra), ERROR, "GetReal with NULL vr")
        h.expect(get(c, vrs(VR_THETA), 1, None, *extra), ERROR, "GetReal with NULL values")
        h.expect(get(c, None, 0, None, *(0 for _ in extra)), OK, "GetReal of nothing")
        h.expect(h.f(f"{h.prefix}SetDebugLogging")(c, 1, 2, None), ERROR, "SetDebugLogging with NULL categories")
        h.expect(
            h.f(f"{h.prefix}GetFMUstate" if h.prefix == "fmi2" else "fmi3GetFMUState")(c, None),
            ERROR,
            "GetFMUstate(NULL)",
        )
        h.free(c)


def case_instantiate(h: Child) -> None:
    for kind in ("me", "cs"):
        h.check(not h.new(kind, guid=b"{not-the-guid}"), "wrong GUID accepted")
        h.check(h.logged("unknown"), "wrong GUID not logged")
        h.check(not h.new(kind, guid=None, name=None), "NULL instance name accepted")
        h.check(not h.new(kind, guid=b"{not-the-guid}", logger=False), "wrong GUID accepted (no logger)")
        c = h.new(kind, logger=False)  # logger may be NULL
        h.check(bool(c), "instantiate without logger failed")
        h.expect(h.f(f"{h.prefix}Terminate")(c), ERROR, "error without a logger")
        h.free(c)
    if h.prefix == "fmi2":
        h.check(not h.f("fmi2Instantiate")(b"x", 1, h.guid, b"", None, 0, 0), "NULL callbacks accepted")
        h.check(not h.f("fmi2Instantiate")(b"x", 7, h.guid, b"", ct.byref(h.callbacks), 0, 0), "fmuType 7 accepted")
        h.check(not h.f("fmi2Instantiate")(b"x", 1, None, b"", ct.byref(h.callbacks), 0, 0), "NULL GUID accepted")
        h.check(h.f("fmi2GetVersion")() == b"2.0" and h.f("fmi2GetTypesPlatform")() == b"default", "version")
    else:
        f = h.f("fmi3InstantiateCoSimulation")
        null_cb = ct.cast(None, h.sigs["fmi3InstantiateCoSimulation"][0][11])
        h.check(
            not f(b"x", h.guid, b"", False, False, True, False, None, 0, None, h._logger, null_cb),
            "eventModeUsed accepted",
        )
        se = h.f("fmi3InstantiateScheduledExecution")
        nulls = [ct.cast(None, t) for t in h.sigs["fmi3InstantiateScheduledExecution"][0][7:]]
        h.check(not se(b"x", h.guid, b"", False, False, None, h._logger, *nulls), "scheduled execution accepted")
        h.check(h.f("fmi3GetVersion")() == b"3.0", "version")


def _set(h, c, vr, value):
    if h.prefix == "fmi2":
        return h.f("fmi2SetReal")(c, vrs(vr), 1, doubles(value))
    return h.f("fmi3SetFloat64")(c, vrs(vr), 1, doubles(value), 1)


def _get(h, c, vr):
    out = doubles(0)
    if h.prefix == "fmi2":
        st = h.f("fmi2GetReal")(c, vrs(vr), 1, out)
    else:
        st = h.f("fmi3GetFloat64")(c, vrs(vr), 1, out, 1)
    return st, out[0]


def _step(h, c, t, dt):
    if h.prefix == "fmi2":
        return h.f("fmi2DoStep")(c, t, dt, 1)
    last = ct.c_double()
    return h.f("fmi3DoStep")(c, t, dt, True, None, None, None, ct.byref(last))


def case_bad_values(h: Child) -> None:
    drive = drive2 if h.prefix == "fmi2" else drive3
    c = drive(h, "cs", "inst")
    nan, inf = float("nan"), float("inf")
    h.expect(_set(h, c, VR_V_M, nan), ERROR, "NaN input")
    h.expect(_set(h, c, 12, inf), ERROR, "infinite parameter")
    h.expect(_set(h, c, 12, -1.0), ERROR, "negative mass")
    h.expect(_set(h, c, 999, 1.0), ERROR, "invalid value reference")
    h.expect(_set(h, c, 0, 1.0), ERROR, "setting time")
    h.expect(_set(h, c, VR_THETA, 1.0), ERROR, "setting an output")
    h.expect(_set(h, c, VR_SUBSTEPS, 1.0), ERROR, "SetReal on an Integer")
    h.check(h.logged("not finite") and h.logged("invalid value reference"), "reasons not logged")
    if h.prefix == "fmi2":
        h.expect(h.f("fmi2SetInteger")(c, vrs(VR_SUBSTEPS), 1, (ct.c_int * 1)(0)), ERROR, "substeps 0")
        h.expect(h.f("fmi2GetString")(c, vrs(VR_THETA), 1, (ct.c_char_p * 1)()), ERROR, "no strings")
    else:
        h.expect(h.f("fmi3SetInt32")(c, vrs(VR_SUBSTEPS), 1, (ct.c_int32 * 1)(0), 1), ERROR, "substeps 0")
        h.expect(h.f("fmi3SetFloat64")(c, vrs(VR_V_M, 12), 2, doubles(1.0, 2.0), 1), ERROR, "nValues mismatch")
        h.expect(h.f("fmi3GetFloat32")(c, vrs(VR_THETA), 1, (ct.c_float * 1)(), 1), ERROR, "no Float32")
        h.expect(h.f("fmi3SetFloat32")(c, None, 0, None, 0), OK, "empty Float32 request")
        h.expect(h.f("fmi3GetUInt64")(c, vrs(VR_THETA), 1, (ct.c_uint64 * 1)(), 1), ERROR, "no UInt64")
    # eta_m in (0, 1]: FMI has no exclusive bounds, so min is the smallest value accepted (the
    # smallest positive normal number); 0 is refused when set, naming the variable.
    h.expect(_set(h, c, 12 + 9, 0.0), ERROR, "eta_m = 0 is below min")
    h.check(h.logged("eta_m = 0 is below its minimum"), "eta_m not named")
    h.expect(_set(h, c, 12 + 9, sys.float_info.min), OK, "eta_m = its min")
    if h.prefix == "fmi2":
        h.expect(h.f("fmi2SetupExperiment")(c, 0, 0.0, 0.0, 0, 0.0), OK, "setup")
        h.expect(h.f("fmi2EnterInitializationMode")(c), OK, "enter init")
    else:
        h.expect(h.f("fmi3EnterInitializationMode")(c, False, 0.0, 0.0, False, 0.0), OK, "enter init")
    h.expect(_set(h, c, 12 + 9, 0.69), OK, "back to the paper's eta_m")
    h.expect(h.f(f"{h.prefix}ExitInitializationMode")(c), OK, "exit init")
    # Bad steps leave the instance usable.
    for dt in (0.0, -1e-3, nan, inf):
        h.expect(_step(h, c, 0.0, dt), ERROR, f"step size {dt}")
    h.expect(_step(h, c, 0.5, 0.001), ERROR, "wrong communication point")
    h.expect(_set(h, c, VR_V_M, nan), ERROR, "NaN input in step mode")
    h.expect(_step(h, c, 0.0, 0.001), OK, "good step after bad calls")
    st, t = _get(h, c, 0)
    h.check(st == OK and t == 0.001, f"time after one step: {t}")
    h.free(c)


def case_divergence(h: Child) -> None:
    drive = drive2 if h.prefix == "fmi2" else drive3
    c = drive(h, "cs", "step")
    h.expect(_step(h, c, 0.0, 0.001), OK, "step")
    state = ct.c_void_p()
    get_state = h.f("fmi2GetFMUstate" if h.prefix == "fmi2" else "fmi3GetFMUState")
    set_state = h.f("fmi2SetFMUstate" if h.prefix == "fmi2" else "fmi3SetFMUState")
    h.expect(get_state(c, ct.byref(state)), OK, "get state")
    _, theta = _get(h, c, VR_STATE + 2)
    h.expect(_set(h, c, VR_V_M, 1e300), OK, "huge but finite input")
    h.expect(_step(h, c, 0.001, 0.01), DISCARD, "diverging step")
    h.check(h.logged("diverged"), "divergence not logged")
    st, t = _get(h, c, 0)
    h.check(st == OK and t == 0.001, "time moved by a discarded step")
    st, x = _get(h, c, VR_STATE + 2)
    h.check(st == OK and x == theta, "state changed by a discarded step")
    if h.prefix == "fmi2":
        h.expect(_step(h, c, 0.001, 0.001), ERROR, "step after discard (stepFailed)")
        last = ct.c_double()
        h.expect(h.f("fmi2GetRealStatus")(c, 2, ct.byref(last)), OK, "last successful time")
        h.check(last.value == 0.001, "last successful time value")
        h.expect(set_state(c, state), OK, "restore after failure")
    else:
        last = ct.c_double()
        h.expect(h.f("fmi3DoStep")(c, 0.001, 0.01, True, None, None, None, ct.byref(last)), DISCARD, "again")
        h.check(last.value == 0.001, "lastSuccessfulTime")
    h.expect(_set(h, c, VR_V_M, 1.0), OK, "sane input")
    h.expect(_step(h, c, 0.001, 0.001), OK, "continue after the discard")
    h.expect(
        h.f(f"{h.prefix}FreeFMUstate" if h.prefix == "fmi2" else "fmi3FreeFMUState")(c, ct.byref(state)),
        OK,
        "free state",
    )
    h.check(not state.value, "freed state pointer not cleared")
    h.expect(h.f(f"{h.prefix}Terminate")(c), OK, "terminate cleanly")
    h.free(c)
    # Model Exchange: non-finite states are refused.
    c = drive(h, "me", "cont")
    setx = h.f(f"{h.prefix}SetContinuousStates")
    h.expect(setx(c, doubles(0, float("nan"), 0, 0), 4), ERROR, "NaN state")
    h.expect(setx(c, doubles(0, 0, 0), 3), ERROR, "wrong number of states")
    h.expect(setx(c, doubles(0, 0.1, 0, 0), 4), OK, "good states")
    h.free(c)


def case_fmu_states(h: Child) -> None:
    v2 = h.prefix == "fmi2"
    drive = drive2 if v2 else drive3
    n = {
        "get": "fmi2GetFMUstate",
        "set": "fmi2SetFMUstate",
        "free": "fmi2FreeFMUstate",
        "size": "fmi2SerializedFMUstateSize",
        "ser": "fmi2SerializeFMUstate",
        "de": "fmi2DeSerializeFMUstate",
    }
    if not v2:
        n = {
            "get": "fmi3GetFMUState",
            "set": "fmi3SetFMUState",
            "free": "fmi3FreeFMUState",
            "size": "fmi3SerializedFMUStateSize",
            "ser": "fmi3SerializeFMUState",
            "de": "fmi3DeserializeFMUState",
        }
    c = drive(h, "cs", "step")
    s = ct.c_void_p()
    h.expect(h.f(n["get"])(c, ct.byref(s)), OK, "get")
    size = ct.c_size_t()
    h.expect(h.f(n["size"])(c, s, ct.byref(size)), OK, "size")
    byte = ct.c_char if v2 else ct.c_uint8
    buf = (byte * size.value)()
    h.expect(h.f(n["ser"])(c, s, buf, size.value - 1), ERROR, "serialize into a short buffer")
    h.expect(h.f(n["ser"])(c, s, buf, size.value), OK, "serialize")
    h.expect(h.f(n["set"])(c, None), ERROR, "set NULL state")
    junk = (byte * 64)()
    h.expect(h.f(n["set"])(c, ct.cast(junk, ct.c_void_p)), ERROR, "set a foreign state")
    d = ct.c_void_p()
    h.expect(h.f(n["de"])(c, junk, 64, ct.byref(d)), ERROR, "deserialize garbage")
    raw = bytearray(bytes(buf))
    # The last internal value is a half-word of the sensor's generator: another whole number
    # below 2^32 there is still a valid state.
    last = struct.unpack("<d", raw[-8:])[0]
    raw[-8:] = struct.pack("<d", (last + 1) % 2**32)
    h.expect(h.f(n["de"])(c, (byte * len(raw)).from_buffer(raw), len(raw), ct.byref(d)), OK, "flipped value")
    h.expect(h.f(n["de"])(c, buf, size.value - 3, ct.byref(d)), ERROR, "truncated state")
    h.expect(h.f(n["free"])(c, ct.byref(d)), OK, "free deserialized")
    other = drive(h, "me", "event")  # a state of a CS instance does not fit an ME instance
    h.expect(h.f(n["set"])(other, s), ERROR, "state of another interface type")
    h.free(other)
    h.expect(h.f(n["free"])(c, ct.byref(s)), OK, "free")
    h.expect(h.f(n["free"])(c, ct.byref(s)), OK, "free NULL is a no-op")
    h.free(c)


def _state_functions(h: Child) -> dict[str, typing.Any]:
    v2 = h.prefix == "fmi2"
    names = {
        "get": "GetFMUstate", "set": "SetFMUstate", "free": "FreeFMUstate", "size": "SerializedFMUstateSize",
        "ser": "SerializeFMUstate", "de": "DeSerializeFMUstate",
    } if v2 else {
        "get": "GetFMUState", "set": "SetFMUState", "free": "FreeFMUState", "size": "SerializedFMUStateSize",
        "ser": "SerializeFMUState", "de": "DeserializeFMUState",
    }
    return {k: h.f(h.prefix + n) for k, n in names.items()}


def _serialized(h: Child, c, s) -> bytes:
    fs = _state_functions(h)
    size = ct.c_size_t()
    h.expect(fs["size"](c, s, ct.byref(size)), OK, "size")
    buf = ((ct.c_char if h.prefix == "fmi2" else ct.c_uint8) * size.value)()
    h.expect(fs["ser"](c, s, buf, size.value), OK, "serialize")
    return bytes(buf)


def _deserialize(h: Child, c, raw: bytes):
    """Status of DeSerialize(raw) and the new state (freed again if one was made)."""
    fs = _state_functions(h)
    d = ct.c_void_p()
    byte = ct.c_char if h.prefix == "fmi2" else ct.c_uint8
    st = fs["de"](c, (byte * len(raw)).from_buffer_copy(raw), len(raw), ct.byref(d))
    if d.value:
        fs["free"](c, ct.byref(d))
    return st


#: FmuState's magic before the registry: a forged block full of it passed the old checks.
_OLD_STATE_MAGIC = 0x524F_5450_5354_4154


def case_state_pointers(h: Child) -> None:
    """FMU states the instance did not hand out (or no longer holds): an error, never a crash."""
    fs = _state_functions(h)
    drive = drive2 if h.prefix == "fmi2" else drive3
    c = drive(h, "cs", "step")
    s = ct.c_void_p()
    h.expect(fs["get"](c, ct.byref(s)), OK, "get")
    # fmusim 0.0.39 passes the state itself where a pointer to it is expected.
    before = len(h.messages)
    h.expect(fs["free"](c, ct.cast(s, ct.POINTER(ct.c_void_p))), ERROR, "free(state) instead of free(&state)")
    h.check(len(h.messages) > before, "free(state) not logged")
    h.expect(fs["set"](c, s), OK, "the state survives the refused free")
    # Foreign memory that looks like an old state, a misaligned pointer, a freed state.
    forged = (ct.c_uint64 * 16)(*([_OLD_STATE_MAGIC] * 16))
    fake = ct.c_void_p(ct.addressof(forged))
    odd = ct.c_void_p(ct.addressof(forged) + 1)
    copy = ct.c_void_p(s.value)
    h.expect(fs["free"](c, ct.byref(s)), OK, "free")
    h.check(not s.value, "freed state pointer not cleared")
    size = ct.c_size_t()
    buf = (ct.c_uint8 * 4096)()
    for what, p in (("forged", fake), ("misaligned", odd), ("freed", copy)):
        before = len(h.messages)
        h.expect(fs["set"](c, p), ERROR, f"set a {what} state")
        h.expect(fs["size"](c, p, ct.byref(size)), ERROR, f"size of a {what} state")
        h.expect(fs["ser"](c, p, ct.cast(buf, ct.POINTER(ct.c_char if h.prefix == "fmi2" else ct.c_uint8)), 64),
                 ERROR, f"serialize a {what} state")
        q = ct.c_void_p(p.value)
        h.expect(fs["free"](c, ct.byref(q)), ERROR, f"free a {what} state")
        h.check(q.value == p.value, f"free of a {what} state changed the pointer")
        q = ct.c_void_p(p.value)
        h.expect(fs["get"](c, ct.byref(q)), ERROR, f"get into a {what} state")
        h.check(q.value == p.value, f"get into a {what} state changed the pointer")
        raw = _serialized(h, c, _fresh_state(h, c))
        q = ct.c_void_p(p.value)
        byte = ct.c_char if h.prefix == "fmi2" else ct.c_uint8
        h.expect(fs["de"](c, (byte * len(raw)).from_buffer_copy(raw), len(raw), ct.byref(q)), ERROR,
                 f"deserialize into a {what} state")
        h.check(len(h.messages) - before >= 6, f"{what} state: not every refusal logged")
    # A NULL state inside the pointer is ignored by free (the standard), not by the others.
    h.expect(fs["free"](c, ct.byref(s)), OK, "free(&NULL)")
    h.expect(fs["free"](c, None), ERROR, "free(NULL)")
    h.expect(fs["size"](c, None, ct.byref(size)), ERROR, "size(NULL)")
    # Sizes: the buffer must be exactly the state's size, the out-pointers not NULL.
    s = _fresh_state(h, c)
    h.expect(fs["size"](c, s, None), ERROR, "size into NULL")
    h.expect(fs["size"](c, s, ct.byref(size)), OK, "size")
    n = size.value
    big = ((ct.c_char if h.prefix == "fmi2" else ct.c_uint8) * (n + 8))()
    for m in (0, n - 1, n + 1, 2**63, 2**64 - 1):
        h.expect(fs["ser"](c, s, big, m), ERROR, f"serialize into {m} bytes")
    h.expect(fs["ser"](c, s, None, n), ERROR, "serialize into NULL")
    h.expect(fs["ser"](c, s, big, n), OK, "serialize")
    h.expect(fs["de"](c, big, n, None), ERROR, "deserialize into NULL")
    h.expect(fs["de"](c, None, n, ct.byref(ct.c_void_p())), ERROR, "deserialize from NULL")
    # A size beyond the buffer: refused before a byte past n is read.
    for m in (n + 1, 2**40, 2**63):
        h.expect(fs["de"](c, big, m, ct.byref(ct.c_void_p())), ERROR, f"deserialize {m} bytes")
    # A state where an instance belongs: not an instance.
    h.expect(h.f(f"{h.prefix}Terminate")(s), ERROR, "a state as the instance")
    h.f(f"{h.prefix}FreeInstance")(s)
    h.expect(fs["set"](c, s), OK, "the state is still there")
    # A state handed out by another instance of the same unit may be set (the standard does not
    # tie an FMU state to its instance); it dies with that instance.
    other = drive(h, "cs", "step")
    h.expect(_step(h, c, 0.0, 0.001), OK, "step the first instance")
    h.expect(_set(h, c, VR_V_M, 0.7), OK, "input")
    s1 = _fresh_state(h, c)
    h.expect(fs["set"](other, s1), OK, "set a state of another instance of the unit")
    h.expect(_step(h, c, 0.001, 0.001), OK, "step the first")
    h.expect(_step(h, other, 0.001, 0.001), OK, "step the second from the first's state")
    h.check(_get(h, c, VR_STATE + 2) == _get(h, other, VR_STATE + 2), "the instances differ after the same step")
    h.free(c)
    before = len(h.messages)
    h.expect(fs["set"](other, s1), ERROR, "a state freed with its instance")
    h.check(len(h.messages) > before, "state of a freed instance: not logged")
    h.free(other)


def _fresh_state(h: Child, c) -> ct.c_void_p:
    s = ct.c_void_p()
    h.expect(_state_functions(h)["get"](c, ct.byref(s)), OK, "get a state")
    return s


def _layout(raw: bytes) -> tuple[int, int, int]:
    """(offset of var[0], number of vars, offset of internal[0]) in a serialized state."""
    nvar = int.from_bytes(raw[40:48], "little")
    return 48, nvar, 48 + 8 * nvar + 8


def _with(raw: bytes, offset: int, value: float | int, fmt: str = "<d") -> bytes:
    import struct

    b = bytearray(raw)
    b[offset:offset + struct.calcsize(fmt)] = struct.pack(fmt, value)
    return bytes(b)


def case_state_contents(h: Child) -> None:
    """Deserialized (and so also set) states are checked field by field, as the setters would."""
    drive = drive2 if h.prefix == "fmi2" else drive3
    c = drive(h, "cs", "inst")
    h.expect(_set(h, c, VR_NOISE, 0.01), OK, "noise on theta")
    c_ = c
    if h.prefix == "fmi2":
        h.expect(h.f("fmi2SetupExperiment")(c_, 0, 0.0, 0.0, 0, 0.0), OK, "setup")
        h.expect(h.f("fmi2EnterInitializationMode")(c_), OK, "enter init")
    else:
        h.expect(h.f("fmi3EnterInitializationMode")(c_, False, 0.0, 0.0, False, 0.0), OK, "enter init")
    h.expect(h.f(f"{h.prefix}ExitInitializationMode")(c_), OK, "exit init")
    h.expect(_set(h, c, VR_V_M, 0.3), OK, "input")
    h.expect(_step(h, c, 0.0, 0.001), OK, "step")
    raw = _serialized(h, c, _fresh_state(h, c))
    h.expect(_deserialize(h, c, raw), OK, "the state as it is")
    var, nvar, internal = _layout(raw)
    nan, inf = float("nan"), float("inf")
    bad = [
        ("time = NaN", _with(raw, 24, nan)), ("time = inf", _with(raw, 24, inf)),
        ("sensor.noise_std[1] = -1", _with(raw, var + 8 * VR_NOISE, -1.0)),
        ("noise_period = -1", _with(raw, var + 8 * VR_NOISE_PERIOD, -1.0)),
        ("sensor.seed = -5", _with(raw, var + 8 * VR_SEED, -5.0)),
        ("saturate = 0.5", _with(raw, var + 8 * VR_SATURATE, 0.5)),
        ("substeps = 1.5", _with(raw, var + 8 * VR_SUBSTEPS, 1.5)), ("m_p = -1", _with(raw, var + 8 * 13, -1.0)),
        ("state.theta = NaN", _with(raw, var + 8 * VR_STATE, nan)),
        ("state.alpha_dot = inf", _with(raw, var + 8 * (VR_STATE + 3), -inf)),
        ("V_m = inf", _with(raw, var + 8 * VR_V_M, inf)), ("the time row", _with(raw, var, 1.0)),
        ("mode 200", _with(raw, 16, 200, "<B")), ("mode Event in Co-Simulation", _with(raw, 16, 2, "<B")),
        ("mode ContinuousTime in Co-Simulation", _with(raw, 16, 3, "<B")),
        ("no model in step mode", _with(raw, 18, 0, "<B")), ("model flag 2", _with(raw, 18, 2, "<B")),
        ("parameters pending in step mode", _with(raw, 19, 1, "<B")), ("eval flag 2", _with(raw, 20, 2, "<B")),
        ("a time event in Co-Simulation", _with(raw, 21, 1, "<B")), ("reserved byte", _with(raw, 23, 1, "<B")),
        ("generator half 1.5", _with(raw, internal + 8 * 3, 1.5)),
        ("generator half 2^32", _with(raw, internal + 8 * 4, 2.0**32)),
        ("noise sample NaN", _with(raw, internal, nan)),
        ("next sample time inf", _with(raw, internal + 8 * 2, inf)),
        ("core generator flag 2", _with(raw, internal + 8 * (3 + 8), 2.0)),
        ("core generator word -1", _with(raw, internal + 8 * 3, -1.0)),
    ]
    for what, b in bad:
        before = len(h.messages)
        h.expect(_deserialize(h, c, b), ERROR, what)
        h.check(any(st == ERROR for st, _, _ in h.messages[before:]), f"{what}: not logged")
    # An all-zero xoshiro state would stay zero (and draw zeros) forever.
    zero = raw
    for k in range(8):
        zero = _with(zero, internal + 8 * (3 + k), 0.0)
    h.expect(_deserialize(h, c, zero), ERROR, "all-zero core generator")
    # The instance kept its own state: the next step is the one it would have made.
    st, t = _get(h, c, 0)
    h.check(st == OK and t == 0.001, f"time after the refused states: {t}")
    h.expect(_step(h, c, 0.001, 0.001), OK, "step after the refused states")
    h.free(c)
    # Model Exchange: the continuous states and the time event are checked too.
    m = drive(h, "me", "event")
    raw = _serialized(h, m, _fresh_state(h, m))
    h.expect(_deserialize(h, m, raw), OK, "ME state as it is")
    var, nvar, internal = _layout(raw)
    event_nan = _with(_with(raw, 21, 1, "<B"), 32, nan)
    for what, b in [("ME state.alpha = NaN", _with(raw, var + 8 * (VR_STATE + 1), nan)),
                    ("ME mode Step", _with(raw, 16, 4, "<B")), ("ME time event NaN", event_nan)]:
        h.expect(_deserialize(h, m, b), ERROR, what)
    h.free(m)


def case_threads(h: Child) -> None:
    """One instance called from several threads (the standard forbids it): every call that meets
    another is an error with a message; nothing crashes, and the instance stays usable."""
    import random
    import threading
    import time

    drive = drive2 if h.prefix == "fmi2" else drive3
    fs = _state_functions(h)
    c = drive(h, "cs", "step")
    # Deterministic: thread A is held inside a call (in the logger callback) while B calls.
    inside, release = threading.Event(), threading.Event()
    hold = {"on": False}

    def block_a(status, category, message):
        if hold["on"] and threading.current_thread().name == "A" and category == "logCalls":
            hold["on"] = False
            inside.set()
            release.wait(20)

    h.on_message = block_a
    cats = (ct.c_char_p * 1)(b"logCalls")
    h.expect(h.f(f"{h.prefix}SetDebugLogging")(c, 1, 1, cats), OK, "logCalls on")
    result = {}

    def a():
        result["a"] = _get(h, c, VR_STATE)[0]

    hold["on"] = True
    ta = threading.Thread(target=a, name="A")
    ta.start()
    h.check(inside.wait(20), "thread A never got inside the FMU")
    before = len(h.messages)
    h.expect(_step(h, c, 0.0, 0.001), ERROR, "doStep while another thread is inside")
    h.expect(_get(h, c, VR_THETA)[0], ERROR, "get while another thread is inside")
    h.f(f"{h.prefix}FreeInstance")(c)  # refused: the instance stays
    h.check(sum("another" in m for _, _, m in h.messages[before:]) >= 3, "the concurrent calls were not all logged")
    release.set()
    ta.join(20)
    h.expect(result.get("a"), OK, "the call that was inside")
    # Re-entrant: the logger callback calls the instance it is logging for.
    reentrant = {}

    def reenter(status, category, message):
        if "r" not in reentrant and category == "logCalls":
            reentrant["r"] = _get(h, c, VR_THETA)[0]

    h.on_message = reenter
    h.expect(_get(h, c, VR_STATE)[0], OK, "a call that logs")
    h.expect(reentrant.get("r"), ERROR, "a call from inside the logger callback")
    h.on_message = None
    h.expect(h.f(f"{h.prefix}SetDebugLogging")(c, 0, 1, cats), OK, "logCalls off")
    # Stress: four threads, every kind of call, for about a second.
    statuses: list[int] = []
    stop = time.monotonic() + 1.0

    def worker(seed):
        rng = random.Random(seed)
        s = ct.c_void_p()
        while time.monotonic() < stop:
            k = rng.randrange(6)
            if k == 0:
                st, t = _get(h, c, 0)
                statuses.append(st)
                if st == OK:
                    statuses.append(_step(h, c, t, 0.001))
            elif k == 1:
                statuses.append(_set(h, c, VR_V_M, rng.uniform(-1, 1)))
            elif k == 2:
                statuses.append(_get(h, c, VR_STATE + rng.randrange(4))[0])
            elif k == 3:
                statuses.append(fs["get"](c, ct.byref(s)))
            elif k == 4 and s.value:
                statuses.append(fs["set"](c, s))
            elif k == 5 and s.value:
                statuses.append(fs["free"](c, ct.byref(s)))
        for _ in range(10000):  # the last state goes, once no other thread is inside
            if not s.value or fs["free"](c, ct.byref(s)) == OK:
                break

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    print(f"stress: {len(statuses)} calls, {statuses.count(ERROR)} refused or failed")
    h.check(set(statuses) <= {OK, ERROR}, f"statuses {sorted(set(statuses))}")
    h.check(statuses.count(OK) > 100, f"only {statuses.count(OK)} calls succeeded")
    st, t = _get(h, c, 0)
    h.expect(st, OK, "get time after the threads")
    h.expect(_step(h, c, t, 0.001), OK, "step after the threads")
    h.free(c)


def case_huge_lengths(h: Child) -> None:
    """A length no array can have: an error (the buffers are allocated fallibly), not an
    allocation failure that aborts the process; the instance stays usable."""
    drive = drive2 if h.prefix == "fmi2" else drive3
    c = drive(h, "cs", "step")
    n = 2**59
    x, i = doubles(0.0), (ct.c_int32 * 1)()
    if h.prefix == "fmi2":
        calls = [("GetReal", h.f("fmi2GetReal")(c, vrs(VR_THETA), n, x)),
                 ("SetReal", h.f("fmi2SetReal")(c, vrs(VR_V_M), n, x)),
                 ("GetInteger", h.f("fmi2GetInteger")(c, vrs(VR_SUBSTEPS), n, i))]
    else:
        calls = [("GetFloat64", h.f("fmi3GetFloat64")(c, vrs(VR_THETA), n, x, n)),
                 ("SetFloat64", h.f("fmi3SetFloat64")(c, vrs(VR_V_M), n, x, n)),
                 ("GetInt32", h.f("fmi3GetInt32")(c, vrs(VR_SUBSTEPS), n, i, n))]
    for what, st in calls:
        h.expect(st, ERROR, f"{what} of 2^59 values")
    h.check(h.logged("do not fit in memory"), "the length is not named")
    h.expect(_step(h, c, 0.0, 0.001), OK, "step after the refused calls")
    h.free(c)


def case_logging(h: Child) -> None:
    c = (drive2 if h.prefix == "fmi2" else drive3)(h, "cs", "inst")
    cats = (ct.c_char_p * 2)(b"logEvents", b"nonsense")
    h.expect(h.f(f"{h.prefix}SetDebugLogging")(c, 1, 2, cats), ERROR, "unknown category")
    h.check(h.logged("unknown log category"), "unknown category not logged")
    h.expect(h.f(f"{h.prefix}SetDebugLogging")(c, 1, 1, cats), OK, "logEvents on")
    before = len(h.messages)
    if h.prefix == "fmi2":
        h.f("fmi2EnterInitializationMode")(c)
    else:
        h.f("fmi3EnterInitializationMode")(c, False, 0.0, 0.0, False, 0.0)
    h.check(any(cat == "logEvents" for _, cat, _ in h.messages[before:]), "no logEvents message")
    h.expect(h.f(f"{h.prefix}SetDebugLogging")(c, 0, 0, None), OK, "all off")
    before = len(h.messages)
    h.expect(
        h.f(f"{h.prefix}EnterInitializationMode")(c, *(() if h.prefix == "fmi2" else (False, 0.0, 0.0, False, 0.0))),
        ERROR,
        "wrong state",
    )
    h.check(len(h.messages) == before, "logged although all categories are off")
    h.expect(h.f(f"{h.prefix}SetDebugLogging")(c, 1, 1, (ct.c_char_p * 1)(b"logStatusError")), OK, "errors on")
    h.expect(h.f(f"{h.prefix}Terminate")(c), ERROR, "wrong state")
    h.check(h.messages[-1][1] == "logStatusError" and h.messages[-1][0] == ERROR, "error category")
    h.free(c)


def case_versions_do_not_mix(h: Child) -> None:
    other = Child(sys.argv[1], sys.argv[2], "fmi3" if h.prefix == "fmi2" else "fmi2")
    c = other.new("cs")
    h.check(bool(c), "instantiate")
    h.expect(h.f(f"{h.prefix}Terminate")(c), ERROR, "instance of the other FMI version")
    other.free(c)


def _units() -> dict[str, tuple[str, list[int]]]:
    """{unit: (GUID, value references of its Boolean variables)} (from the pytest side)."""
    import json
    import os

    return json.loads(os.environ["ROTPEN_FMU_UNITS"])


def case_booleans(h: Child) -> None:
    """fmi2SetBoolean / fmi3SetBoolean with a value other than false (0) and true (1): an error
    with a logged message naming the variable, for every Boolean of every unit; nothing is
    written (the value reads back unchanged)."""
    v2 = h.prefix == "fmi2"
    for unit, (guid, booleans) in _units().items():
        c = h.new("cs", guid=guid.encode())
        h.check(bool(c), f"{unit}: instantiate")
        for vr in booleans:
            for bad in (2, 255) if not v2 else (2, 255, -1):
                before = len(h.messages)
                if v2:
                    st = h.f("fmi2SetBoolean")(c, vrs(vr), 1, (ct.c_int * 1)(bad))
                else:
                    raw = (ct.c_uint8 * 1)(bad % 256)
                    arg = ct.cast(raw, h.sigs["fmi3SetBoolean"][0][3])
                    st = h.f("fmi3SetBoolean")(c, vrs(vr), 1, arg, 1)
                h.expect(st, ERROR, f"{unit} vr {vr} = {bad}")
                h.check(any("is not a Boolean" in m for _, _, m in h.messages[before:]), f"{unit} vr {vr}: no log")
            for good in (0, 1):
                if v2:
                    st = h.f("fmi2SetBoolean")(c, vrs(vr), 1, (ct.c_int * 1)(good))
                else:
                    st = h.f("fmi3SetBoolean")(c, vrs(vr), 1, (ct.c_bool * 1)(bool(good)), 1)
                h.expect(st, OK, f"{unit} vr {vr} = {good}")
        h.free(c)


def case_event_mode_twice(h: Child) -> None:
    """Model Exchange: EnterEventMode from Continuous-Time Mode; again while in Event Mode it is
    an error in FMI 3 (the state tables list it in Continuous-Time Mode only), allowed in FMI 2
    (its table allows it in Event Mode)."""
    drive = drive2 if h.prefix == "fmi2" else drive3
    c = drive(h, "me", "cont")
    enter = h.f(f"{h.prefix}EnterEventMode")
    h.expect(enter(c), OK, "from Continuous-Time Mode")
    before = len(h.messages)
    h.expect(enter(c), OK if h.prefix == "fmi2" else ERROR, "again in Event Mode")
    if h.prefix == "fmi3":
        h.check(any("not allowed in mode Event" in m for _, _, m in h.messages[before:]), "not logged")
        h.expect(_update3(h, c), OK, "the instance is still in Event Mode")
    h.free(c)


def case_time_beyond_its_resolution(h: Child) -> None:
    """An instance started at t = 1e17 s (resolution 16 s): a 1 ms step cannot advance its time
    and is refused with a logged reason; the time stays. At t = 1e6 s the same step is taken."""
    f = h.f
    for t0, ok in ((1e17, False), (1e6, True)):
        c = h.new("cs")
        if h.prefix == "fmi2":
            h.expect(f("fmi2SetupExperiment")(c, 0, 0.0, t0, 0, 0.0), OK, f"setup at {t0}")
            h.expect(f("fmi2EnterInitializationMode")(c), OK, "enter init")
        else:
            h.expect(f("fmi3EnterInitializationMode")(c, False, 0.0, t0, False, 0.0), OK, f"enter init at {t0}")
        h.expect(f(f"{h.prefix}ExitInitializationMode")(c), OK, "exit init")
        before = len(h.messages)
        h.expect(_step(h, c, t0, 1e-3), OK if ok else ERROR, f"1 ms at t = {t0}")
        st, t = _get(h, c, 0)
        if ok:
            h.check(st == OK and t == t0 + 1e-3, f"time after the step: {t}")
        else:
            h.check(any("resolution" in m for _, _, m in h.messages[before:]), "reason not logged")
            h.check(st == OK and t == t0, f"time after the refused step: {t}")
        h.free(c)


CASES = {name[5:]: fn for name, fn in globals().items() if name.startswith("case_")}


def child_main() -> int:
    lib, guid, case = sys.argv[1:4]
    prefix, name = case.split(":")
    h = Child(lib, guid, prefix)
    CASES[name](h)
    for f in h.failures:
        print("FAIL", f)
    print("OK" if not h.failures else f"{len(h.failures)} failures")
    return 1 if h.failures else 0


if __name__ == "__main__":
    sys.exit(child_main())


# ---------------------------------------------------------------- pytest side

import pytest  # noqa: E402

pytestmark = pytest.mark.skipif(shutil.which("cargo") is None, reason="building FMUs needs cargo")


@pytest.fixture(scope="session")
def target(fmus, tmp_path_factory):
    import zipfile

    from fmpy import read_model_description

    out = tmp_path_factory.mktemp("fmus_misuse")
    md = read_model_description(str(fmus[("RotpenPlant", "2")]))
    # The library exactly as shipped inside the FMU.
    with zipfile.ZipFile(fmus[("RotpenPlant", "2")]) as zf:
        zf.extract("binaries/linux64/RotpenPlant.so", out)
    units: dict[str, dict[str, tuple[str, list[int]]]] = {"fmi2": {}, "fmi3": {}}
    for (unit, version), path in fmus.items():
        m = read_model_description(str(path))
        units[f"fmi{version}"][unit] = (m.guid, [v.valueReference for v in m.modelVariables if v.type == "Boolean"
                                                 and v.causality in ("parameter", "input")])
    assert all(b for u in units.values() for _, b in u.values()), "every unit has a settable Boolean"
    return str(out / "binaries/linux64/RotpenPlant.so"), md.guid, units


@pytest.mark.parametrize("prefix", ["fmi2", "fmi3"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_misuse_in_subprocess(target, prefix, case):
    import json
    import os

    lib, guid, units = target
    env = {**os.environ, "ROTPEN_FMU_UNITS": json.dumps(units[prefix])}
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), lib, guid, f"{prefix}:{case}"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    assert proc.stdout.strip().endswith("OK")
