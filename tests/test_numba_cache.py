"""deltacomp._numba_cache: the kernels are read from numba's cache without a registry refresh,
give the same bits as after a refresh, and a miss or an error goes to numba's own method."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import types

import numpy as np
import pytest

numba = pytest.importorskip("numba")

from numba.core.dispatcher import Dispatcher  # noqa: E402

from deltacomp import _numba_cache  # noqa: E402

# What the subprocess computes: the rotary batched and one-point inverse, the linear family's
# batched inverse and the Ryu formatter (texts and CSV lines), with the hex of every result's bits.
_CODE = r"""
import json, sys
import numpy as np
import deltacomp as dc
from deltacomp import _fast, backends
from deltacomp.io import _shortest
from deltacomp.robots import load_robot
with backends.backend("numba"):
    rot = dc.DeltaRobot.paper()
    P = np.random.default_rng(3).uniform(-40, 40, (5000, 3)) + [0.0, -500.0, 0.0]
    theta = rot.solve_inverse(P).theta
    one = rot.inverse(np.array([1.5, -510.0, -2.25]))
    lin = load_robot("printer")
    carriages = lin.inverse(np.random.default_rng(4).uniform(-20, 20, (5000, 3)) + [0.0, 30.0, 0.0])
    text = _shortest.format_shortest(theta[:, 0].copy())
    lines = _shortest.csv_lines([text, theta[:, 1].copy()])
    t2 = dc.load_robot("paper-table2")
    reached = t2.forward(theta)
    errors = dc.position_error(t2, P, "exact")
    comp = dc.compensate(t2, P, "exact").theta
    jac = dc.parameter_jacobian(t2, P)
    amp = _fast.amplification_bound(P, theta, rot._kernel_table.reshape(3, -1))
    lin_back = lin.forward(carriages)
print(json.dumps({
    "theta": theta.tobytes().hex(), "one": one.tobytes().hex(),
    "carriages": np.asarray(carriages).tobytes().hex(),
    "text": text.buffers()[2].to_pybytes().hex(), "lines": lines.tobytes().hex(),
    "reached": reached.tobytes().hex(), "errors": errors.tobytes().hex(),
    "comp": comp.tobytes().hex(), "jac": jac.tobytes().hex(), "amp": amp.tobytes().hex(),
    "lin_back": lin_back.tobytes().hex(),
    # imported by numba's refresh (its registries), not by reading a cached kernel
    "registries": [m for m in ("numba.np.arraymath", "numba.cpython.setobj",
                               "numba.cpython.listobj") if m in sys.modules],
}))
"""


def _run(code: str) -> dict:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.splitlines()[-1])


def _kernel_dispatchers():
    from deltacomp import _fast
    from deltacomp.io import _shortest
    from deltacomp.linear import _kernels

    for mod in (_fast, _shortest, _kernels):
        for name, value in vars(mod).items():
            if isinstance(value, Dispatcher):
                yield f"{mod.__name__}.{name}", value


def test_every_kernel_is_made_by_deltacomps_njit():
    found = dict(_kernel_dispatchers())
    # the entry points the library calls are among them (so the scan sees the kernels)
    for name in ("deltacomp._fast._inv_run", "deltacomp._fast.inverse_point_at",
                 "deltacomp.io._shortest.write_texts", "deltacomp.linear._kernels.inverse_point_vec"):
        assert name in found, name
    plain = [name for name, d in found.items() if not _numba_cache.loads_without_refresh(d)]
    assert not plain, f"made by numba.njit, not deltacomp._numba_cache.njit: {plain}"


def test_a_second_process_loads_without_refresh_and_gets_the_same_bits():
    first = _run(_CODE)  # compiles or loads, and writes the cache
    second = _run(_CODE)  # loads from the cache: no refresh
    assert second["registries"] == [], \
        "numba's registries were loaded: the kernels were not read without a refresh"
    refreshed = _run("from numba.core.registry import cpu_target\n"
                     "cpu_target.target_context.refresh()\n" + _CODE)
    assert len(refreshed["registries"]) == 3  # the marker modules do show a refresh
    for key in ("theta", "one", "carriages", "text", "reached", "errors", "comp", "jac", "amp",
                "lin_back"):
        assert second[key] == first[key] == refreshed[key], key


class _FakeCache:
    """What the wrapper needs of numba's Cache: ``_load_overload``, the IO guard and numba's
    own ``load_overload``."""

    def __init__(self, result=None, error=None):
        self.result, self.error = result, error
        self.calls: list[str] = []

    @contextlib.contextmanager
    def _guard_against_spurious_io_errors(self):
        yield

    def _load_overload(self, sig, ctx):
        self.calls.append("lazy")
        if self.error is not None:
            raise self.error
        return self.result

    def load_overload(self, sig, ctx):
        self.calls.append("numba")
        if self.error is not None and self.numba_fails:
            raise self.error
        return "compiled"

    numba_fails = False

    def save_overload(self, sig, data):
        self.calls.append("save")
        if self.error is not None and self.numba_fails:
            raise self.error


def _wrapped(cache, monkeypatch):
    inits = []
    monkeypatch.setattr(_numba_cache, "_nrt", types.SimpleNamespace(
        rtsys=types.SimpleNamespace(initialize=lambda ctx: inits.append(ctx))))
    _numba_cache._without_refresh(types.SimpleNamespace(_cache=cache))
    return inits


def test_a_hit_skips_numbas_method_and_initializes_the_runtime(monkeypatch):
    cache = _FakeCache(result="cached")
    inits = _wrapped(cache, monkeypatch)
    assert cache.load_overload("sig", "ctx") == "cached"
    assert cache.calls == ["lazy"] and inits == ["ctx"]


@pytest.mark.parametrize("kind", ["miss", "error"])
def test_a_miss_or_an_error_goes_to_numbas_own_method(monkeypatch, kind):
    cache = _FakeCache(error=OSError("index unreadable") if kind == "error" else None)
    _wrapped(cache, monkeypatch)
    assert cache.load_overload("sig", "ctx") == "compiled"
    assert cache.calls == ["lazy", "numba"]


def test_a_damaged_file_numba_cannot_read_is_compiled_with_a_warning(monkeypatch):
    cache = _FakeCache(error=EOFError("Ran out of input"))
    cache.numba_fails = True
    _wrapped(cache, monkeypatch)
    with pytest.warns(RuntimeWarning, match="could not be read .EOFError: Ran out of input"):
        assert cache.load_overload("sig", "ctx") is None  # None: numba compiles it
    with pytest.warns(RuntimeWarning, match="could not be updated"):
        assert cache.save_overload("sig", "data") is None
    assert cache.calls == ["lazy", "numba", "save"]


def test_wrapping_twice_keeps_one_layer(monkeypatch):
    cache = _FakeCache()
    _wrapped(cache, monkeypatch)
    _numba_cache._without_refresh(types.SimpleNamespace(_cache=cache))
    assert cache.load_overload("sig", "ctx") == "compiled"
    assert cache.calls == ["lazy", "numba"]  # not lazy twice


def test_a_numba_without_the_private_methods_gets_plain_njit():
    class Bare:
        def load_overload(self, sig, ctx):
            return None

    d = types.SimpleNamespace(_cache=Bare())
    _numba_cache._without_refresh(d)
    assert not _numba_cache.loads_without_refresh(d)


def test_njit_in_both_forms_and_without_cache():
    def f(x):
        return x + 1.0

    def g(x):
        return x * 2.0

    a = _numba_cache.njit(f)
    b = _numba_cache.njit(cache=False)(g)
    assert a(1.0) == 2.0 and b(3.0) == 6.0
    assert np.array_equal(b(np.arange(3.0)), [0.0, 2.0, 4.0])
    assert not _numba_cache.loads_without_refresh(b)  # no cache: nothing to load


_KERNEL_MODULE = """
from deltacomp._numba_cache import njit


@njit(cache=True)
def twice_plus_one(x):
    return 2.0 * x + 1.0
"""

_CALL = """
import json, sys, warnings
sys.path.insert(0, {folder!r})
warnings.simplefilter("always")
with warnings.catch_warnings(record=True) as caught:
    import kmod
    value = kmod.twice_plus_one(20.0)
print(json.dumps({{"value": value, "hits": sum(kmod.twice_plus_one.stats.cache_hits.values()),
                  "warnings": [str(w.message) for w in caught],
                  "registries": "numba.np.arraymath" in sys.modules}}))
"""


def _cache_files(folder, suffix):
    return sorted((folder / "__pycache__").glob(f"kmod.twice_plus_one-*{suffix}"))


def test_a_real_cache_is_read_without_refresh_and_a_damaged_one_is_compiled_again(tmp_path):
    (tmp_path / "kmod.py").write_text(_KERNEL_MODULE)
    call = _CALL.format(folder=str(tmp_path))
    first = _run(call)  # compiles, writes the index and the data file
    assert first == {"value": 41.0, "hits": 0, "warnings": [], "registries": True}
    second = _run(call)
    assert second == {"value": 41.0, "hits": 1, "warnings": [], "registries": False}

    # a truncated data file: compiled again with a warning, and the file rewritten
    (data,) = _cache_files(tmp_path, ".nbc")
    data.write_bytes(data.read_bytes()[:20])
    third = _run(call)
    assert third["value"] == 41.0 and third["hits"] == 0
    assert len(third["warnings"]) == 1 and "could not be read" in third["warnings"][0]
    assert str(tmp_path / "__pycache__") in third["warnings"][0]
    assert _run(call) == second  # healed: read from the cache again

    # a damaged index: compiled in each process, with a warning to read and to update
    (index,) = _cache_files(tmp_path, ".nbi")
    index.write_bytes(index.read_bytes()[:30])
    fourth = _run(call)
    assert fourth["value"] == 41.0 and fourth["hits"] == 0
    assert [("could not be read" in w, "could not be updated" in w) for w in fourth["warnings"]] \
        == [(True, False), (False, True)]


def test_one_point_paths_run_without_the_jit():
    """NUMBA_DISABLE_JIT=1 (numba's debugging switch) makes every kernel a plain function: the
    one-point paths must not ask it for compiled entry points."""
    code = (
        "import json, numpy as np, deltacomp as dc\n"
        "from deltacomp.robots import load_robot\n"
        "r, lin = dc.DeltaRobot.paper(), load_robot('printer')\n"
        "a = r.inverse(np.array([1.0, -500.0, 2.0]))\n"
        "c = lin.inverse(np.array([1.0, 30.0, 2.0]))\n"
        "print(json.dumps([a.tolist(), c.tolist(), lin.forward(c).tolist()]))\n")
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=env)
    a, c, back = json.loads(out.stdout.splitlines()[-1])
    from deltacomp import backends
    from deltacomp.robots import load_robot

    with backends.backend("numba"):
        from deltacomp import DeltaRobot

        want_a = DeltaRobot.paper().inverse(np.array([1.0, -500.0, 2.0]))
        want_c = load_robot("printer").inverse(np.array([1.0, 30.0, 2.0]))
    np.testing.assert_allclose(a, want_a, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c, want_c, rtol=0, atol=1e-9)
    np.testing.assert_allclose(back, [1.0, 30.0, 2.0], rtol=0, atol=1e-9)
