"""The FFT floor of a chain: its own FFT calls, recorded while it runs and replayed alone.

:func:`record_ffts` runs a function under ``sys.setprofile`` (an observer: nothing is replaced or
wrapped) and notes every outermost call into numpy's FFTs (``numpy/fft/_pocketfft.py``: ``rfft``,
``irfft``, ``fft``, ``rfftn``, ...) and scipy's (``scipy/fft/_pocketfft/basic.py``: ``r2c``,
``c2r``, ``c2c``, ``r2cn``, ...; what ``scipy.fft`` and ``scipy.signal``'s FFT convolutions
reach): the function, the shapes and dtypes of its array arguments and its other arguments
(``n``, ``axis``, ``norm``, ``workers``, ...). Calls inside a recorded call (numpy's ``rfftn``
calling ``rfft``) are not counted twice.

:func:`replay` builds arrays of the recorded shapes and dtypes once (values from a fixed seed;
pocketfft's time does not depend on them) and times the calls alone, in the recorded order:
what the chain's FFTs cost without anything around them. A chain's time over its floor says how
much goes elsewhere (elementwise work, copies, the interpreter, other native code).
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

_NUMPY_FFT = os.path.join("numpy", "fft", "_pocketfft.py")
_SCIPY_FFT = os.path.join("scipy", "fft", "_pocketfft", "basic.py")
_NUMPY_NAMES = {"fft", "ifft", "rfft", "irfft", "hfft", "ihfft", "fftn", "ifftn", "rfftn", "irfftn",
                "fft2", "ifft2", "rfft2", "irfft2"}
_SCIPY_NAMES = {"c2c", "r2c", "c2r", "c2cn", "r2cn", "c2rn", "hfft", "ihfft"}


def _target(code) -> tuple[str, str] | None:
    f = code.co_filename
    if code.co_name in _NUMPY_NAMES and f.endswith(_NUMPY_FFT):
        return "numpy", code.co_name
    if code.co_name in _SCIPY_NAMES and f.endswith(_SCIPY_FFT):
        return "scipy", code.co_name
    return None


def _describe(value):
    if isinstance(value, np.ndarray):
        return ("array", value.shape, value.dtype.str)
    if isinstance(value, (list, tuple)) and value and all(isinstance(v, (int, np.integer)) for v in value):
        return ("value", tuple(int(v) for v in value))
    return ("value", value)


def record_ffts(fn, *args, **kwargs):
    """``(fn(*args, **kwargs), calls)``: the result and the list of outermost FFT calls made."""
    calls: list = []
    depth = [0]  # inside a recorded call
    stack: list = []

    def prof(frame, event, arg):
        if event == "call":
            t = _target(frame.f_code)
            stack.append(t is not None)
            if t is not None:
                if depth[0] == 0:
                    code = frame.f_code
                    names = code.co_varnames[: code.co_argcount + code.co_kwonlyargcount]
                    loc = frame.f_locals
                    calls.append((t, {k: _describe(loc[k]) for k in names if k in loc}))
                depth[0] += 1
        elif event == "return" and stack:
            if stack.pop():
                depth[0] -= 1

    old = sys.getprofile()
    sys.setprofile(prof)
    try:
        out = fn(*args, **kwargs)
    finally:
        sys.setprofile(old)
    return out, calls


def _function(lib: str, name: str):
    if lib == "numpy":
        return getattr(np.fft, name)
    from scipy.fft._pocketfft import basic

    return getattr(basic, name)


def prepare(calls: list, seed: int = 0) -> list:
    """The replayable form of ``calls``: ``(function, kwargs with arrays)`` each. One array per
    distinct (argument, shape, dtype), shared by the calls that have it, so the memory is that of
    one sample's FFT inputs, not of every call's (the values do not change pocketfft's time)."""
    rng = np.random.default_rng(seed)
    arrays: dict = {}
    out = []
    for (lib, name), desc in calls:
        kw = {}
        for k, d in desc.items():
            if d[0] == "array":
                shape, dtype = tuple(d[1]), np.dtype(d[2])
                key = (k == "out", shape, dtype.str)
                if key not in arrays:
                    if k == "out":
                        arrays[key] = np.empty(shape, dtype)
                    elif dtype.kind == "c":
                        arrays[key] = (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)).astype(dtype)
                    else:
                        arrays[key] = rng.standard_normal(shape).astype(dtype)
                kw[k] = arrays[key]
            else:
                kw[k] = d[1]
        out.append((_function(lib, name), kw))
    return out


def replay(prepared: list, clock=time.process_time) -> float:
    """Seconds the prepared calls take, called one after another (CPU time of this process by
    default: on a shared machine wall time also counts the waits for a core)."""
    t = clock()
    for f, kw in prepared:
        f(**kw)
    return clock() - t


def summary(calls: list) -> dict:
    """Counts per function and the total number of transformed points (for the results JSON)."""
    by: dict = {}
    for (lib, name), desc in calls:
        by[f"{lib}.{name}"] = by.get(f"{lib}.{name}", 0) + 1
    return {"calls": len(calls), "by_function": by}
