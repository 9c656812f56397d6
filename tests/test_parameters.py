"""The error-source registry (deltacomp.parameters): the layout derived from it, and a toy
source added through it alone flowing through the robot file, the exact and linear models,
sensitivity, tolerance sampling and calibration."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import deltacomp as dc
from deltacomp.parameters import N_PARAMS, REGISTRY, ErrorSource, register_source

PLUGINS = pathlib.Path(__file__).parent / "plugins"


def test_layout_is_the_papers():
    assert N_PARAMS == 25 and REGISTRY.names[-1] == "dd"
    assert dc.parameter_names()[:3] == ["dr1_1", "dr1_2", "dr1_3"] and dc.parameter_names()[24] == "dd"
    assert REGISTRY.slice("Re") == slice(18, 21) and REGISTRY.column("dd") == 24
    assert [s.key for s in REGISTRY][:2] == ["dr1_mm", "dr2_mm"]


@pytest.mark.parametrize("bad", [
    dict(name="x", unit="deg", per_chain=True, quantity="a"),
    dict(name="x", unit="mm", per_chain=True, quantity="D"),
    dict(name="x", unit="mm", per_chain=True, quantity="alpha"),
    dict(name="x", unit="mm", per_chain=True, quantity="length"),
])
def test_a_malformed_source_is_refused(bad):
    with pytest.raises(ValueError, match="source x"):
        ErrorSource(description="", **bad)


def test_the_layout_is_fixed_after_import():
    with pytest.raises(RuntimeError, match="plugin"):
        register_source(ErrorSource("late", "mm", True, "a", "too late"))


_SCRIPT = textwrap.dedent(r"""
    import json, numpy as np, deltacomp as dc
    from deltacomp.parameters import N_PARAMS
    out = {"n_params": N_PARAMS, "names": dc.parameter_names()}
    nominal = dc.DeltaRobot.paper()
    toy = nominal.with_errors(dl=(0.03, -0.02, 0.01))
    same = nominal.with_errors(dc=(0.03, -0.02, 0.01))
    # robot file: the key dl_mm, a round trip
    text = toy.to_toml_string()
    out["toml_has_key"] = "dl_mm" in text
    out["round_trip"] = dc.DeltaRobot.from_toml_string(text) == toy
    P = dc.paper_trajectory(dc.paper_times())
    out["exact_same_as_dc"] = float(np.abs(dc.position_error(toy, P, "exact")
                                           - dc.position_error(same, P, "exact")).max())
    for backend in dc.available_backends():
        with dc.backend(backend):
            K = dc.transfer_coefficients(nominal, P, "linear")
            names = dc.parameter_names()
            i, j = names.index("dl_2"), names.index("dc_2")
            out[f"K_dl_equals_K_dc_{backend}"] = float(np.abs(K[..., i] - K[..., j]).max())
            out[f"linear_vs_exact_{backend}"] = float(np.abs(dc.position_error(toy, P, "linear")
                                                   - dc.position_error(toy, P, "exact")).max())
            Kp = dc.transfer_coefficients(nominal, P, "paper")
            out[f"paper_dl_equals_dc_{backend}"] = float(np.abs(Kp[..., i] - Kp[..., j]).max())
    # sensitivity ranks it
    R = dc.rank_sources(toy, P, "linear")
    out["ranked"] = "dl" in R.sources
    # tolerance: a tolerance file with dl_mm, sampled
    tol = dc.Tolerances.from_toml_string("[tolerances]\ndl_mm = 0.01\n")
    mc = dc.run_monte_carlo(nominal, tol, P[:3], 2048, seed=0)
    out["mc_mean_err"] = float(np.max(mc.rms))
    out["mc_shares"] = sorted(mc.shares.by_source())
    # calibration sees it, and says what it acts as
    poses = dc.calibration.plan_poses(nominal, 30, seed=0).theta
    sim = dc.calibration.simulate_positions(toy, poses, noise_mm=0.0, rng=0)
    idf = dc.calibration.identifiability(nominal, sim.measurements)
    out["candidates_have_dl"] = "dl_1" in idf.names
    out["dependencies"] = [d.acts_as for d in idf.dependencies]
    res = dc.calibrate(nominal, sim.measurements)
    out["calibrated_error_mm"] = float(np.abs(dc.position_error(res.robot, P, "exact")
                                              - dc.position_error(toy, P, "exact")).max())
    print(json.dumps(out))
""")


def test_a_toy_source_flows_through_the_registry_alone(tmp_path):
    """The toy source is one ErrorSource in tests/plugins/deltacomp_toy_source.py, loaded by
    DELTACOMP_PLUGINS in a fresh interpreter: nothing else in deltacomp knows it."""
    env = dict(os.environ, DELTACOMP_PLUGINS="deltacomp_toy_source",
               PYTHONPATH=os.pathsep.join([str(PLUGINS), os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run([sys.executable, "-c", _SCRIPT], capture_output=True, text=True, env=env,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["n_params"] == 28 and out["names"][24:28] == ["dl_1", "dl_2", "dl_3", "dd"]
    assert out["toml_has_key"] and out["round_trip"]
    assert out["exact_same_as_dc"] < 1e-9  # it adds to c, as dc does
    for k, v in out.items():
        if k.startswith(("K_dl_equals", "paper_dl_equals")):
            assert v == 0.0, k
        if k.startswith("linear_vs_exact"):
            assert v < 1e-3, k  # first order in 0.03 mm
    assert out["ranked"] and out["mc_mean_err"] > 0 and "dl" in out["mc_shares"]
    assert out["candidates_have_dl"]
    assert any("dl_" in d and "dc_" in d for d in out["dependencies"]), out["dependencies"]
    assert out["calibrated_error_mm"] < 1e-6  # noise-free: the fit reproduces the toy robot


def test_a_missing_plugin_is_named():
    env = dict(os.environ, DELTACOMP_PLUGINS="no_such_plugin_module")
    r = subprocess.run([sys.executable, "-c", "import deltacomp"], capture_output=True, text=True,
                       env=env, timeout=120)
    assert r.returncode != 0 and "DELTACOMP_PLUGINS" in r.stderr and "no_such_plugin_module" in r.stderr
