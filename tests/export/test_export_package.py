"""Rig test package: generated C compiled with gcc against the numpy controller step
(1e-12) and against the sampled loop of the shared DSS code; checksum and verify."""

from __future__ import annotations

import ctypes
import dataclasses
import json
import shutil
import subprocess

import numpy as np
import pytest
import yaml

from cli import main
from rpb_opt.analysis.rig import analyse_batch, build_loops
from rpb_opt.analysis.rig import variances as rig_variances
from rpb_opt.controllers.dss import discretise_physical, sampled_loop
from rpb_opt.export.codegen import step_numpy
from rpb_opt.export.package import load_package, trial_rig_config
from rpb_opt.export.verify import verify_package
from rpb_opt.families.rig import RigLoopFamily
from rpb_opt.models.rig import rig_matrices
from rpb_opt.search.executors import SerialExecutor
from rpb_opt.search.resolve import load_study_config
from rpb_opt.search.study import Study, run_study

CFG = {
    "name": "exporttest",
    "models": {"rig": {"set": {"analysis.n_freq": 20, "simulation.sample_rate_hz": 2000.0}}},
    "space": [
        {"name": "k_w", "targets": "rig.virtual.k_w", "low": 1e5, "high": 8e5, "scale": "log"},
        {"name": "c_w", "targets": "rig.virtual.c_w", "low": 100, "high": 3000, "scale": "log"},
    ],
    "design": {"kind": "sobol", "size": 16, "seed": 1},
    "objectives": [{"metric": "sync_error_rms"}],
    "uncertainty": {"relative": {"m_w": 0.1}},
    "record": ["spectral_radius_worst"],
    "optimiser": {"method": "none"},
}


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    d = tmp_path_factory.mktemp("export")
    run_study(load_study_config(data=CFG), d / "e.sqlite", executor=SerialExecutor())
    rc = main(["study", "export", str(d / "e.sqlite"), "--best", "--out", str(d / "pkg.json"),
               "--c-dir", str(d), "--json"])  # fmt: skip
    assert rc == 0
    return d


def _compile(d):
    gcc = shutil.which("gcc") or shutil.which("cc")
    assert gcc is not None, "compiled-C tests need gcc or cc"
    lib = d / "librpb_dss.so"
    subprocess.run([gcc, "-O2", "-shared", "-fPIC", "-o", str(lib), str(d / "rpb_dss.c"), "-lm"],
                   check=True, capture_output=True)  # fmt: skip
    return ctypes.CDLL(str(lib))


class CStep:
    """ctypes wrapper of a CasADi-generated function (casadi_int = long long)."""

    def __init__(self, lib, name: str, n_in: list[int], n_out: list[int]) -> None:
        self.f = getattr(lib, name)
        ll = ctypes.c_longlong
        sz = [ll(), ll(), ll(), ll()]
        getattr(lib, f"{name}_work")(*[ctypes.byref(s) for s in sz])
        self.iw = (ll * max(1, sz[2].value))()
        self.w = (ctypes.c_double * max(1, sz[3].value))()
        self.n_in, self.n_out = n_in, n_out
        self.sz_arg, self.sz_res = sz[0].value, sz[1].value

    def __call__(self, *args):
        dp = ctypes.POINTER(ctypes.c_double)
        ins = [(ctypes.c_double * n)(*np.asarray(a, float).ravel()) for a, n in
               zip(args, self.n_in, strict=True)]  # fmt: skip
        outs = [(ctypes.c_double * n)() for n in self.n_out]
        arg = (dp * max(self.sz_arg, len(ins)))(*[ctypes.cast(x, dp) for x in ins])
        res = (dp * max(self.sz_res, len(outs)))(*[ctypes.cast(x, dp) for x in outs])
        assert self.f(arg, res, self.iw, self.w, 0) == 0
        return [np.array(o[:]) for o in outs]


def test_c_step_matches_numpy_and_sampled_loop(exported):
    pkg = load_package(exported / "pkg.json")
    ctrl = pkg["controller"]
    lib = _compile(exported)
    nN, nP, m, ny = len(ctrl["discrete"]["Phi_N"]), len(ctrl["discrete"]["Phi_M"]), 2, 2
    step = CStep(lib, "rpb_dss_step", [nN, nP, m, ny, 1], [m, nN, nP])
    output = CStep(lib, "rpb_dss_output", [nN, nP, m, 1], [m])
    rng = np.random.default_rng(0)
    for _ in range(20):
        args = [rng.standard_normal(nN) * 1e-3, rng.standard_normal(nP) * 1e-3,
                rng.standard_normal(m) * 1e-3, rng.standard_normal(ny) * 50,
                rng.standard_normal(1) * 0.1]  # fmt: skip
        c_out = step(*args)
        py_out = step_numpy(ctrl, *args)
        for a, b in zip(c_out, py_out, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(b)))
        np.testing.assert_allclose(output(args[0], args[1], args[2], args[4])[0], py_out[0],
                                   rtol=1e-12, atol=1e-15)  # fmt: skip
    # closed loop: C controller + ZOH plant reproduces the sampled loop of the DSS module
    cfg = Study.load(exported / "e.sqlite").cfg
    rcfg = trial_rig_config(cfg, pkg["parameters"])
    rig = rig_matrices(rcfg.design_params())
    dt = ctrl["dt"]
    plant = discretise_physical(rig.physical, dt)
    from rpb_opt.controllers.dss import design_dss

    dss = design_dss(rig.numerical, rig.physical, list(rcfg.controller.poles))
    assert ctrl["gain"] == "robust"  # the study has an uncertainty box: the robust k_e
    dss = dataclasses.replace(dss, k_e=np.asarray(ctrl["k_e"]))
    loop = sampled_loop(rig.numerical, rig.physical, dss, dt)
    X = np.zeros(loop.n)
    xN, xP, xM = np.zeros(nN), np.zeros(nP), np.zeros(nP)
    r = 0.1 * np.sin(2 * np.pi * 1.3 * dt * np.arange(400))
    for k in range(400):
        w = np.r_[r[k], np.zeros(m + ny)]
        X = loop.A @ X + loop.B @ w
        (u,) = output(xN, xM, xP[:m], [r[k]])
        F = plant.C_i @ xP + plant.D_i @ u
        u2, xN, xM = step(xN, xM, xP[:m], F, [r[k]])
        np.testing.assert_array_equal(u, u2)
        xP = plant.A @ xP + plant.B_u @ u
    np.testing.assert_allclose(np.r_[xN, xP, xM], X, rtol=1e-9, atol=1e-9 * np.max(np.abs(X)))


def test_package_contents_and_verify(exported, capsys):
    pkg = load_package(exported / "pkg.json")
    assert (
        pkg["study"]["trial"]
        == Study.load(exported / "e.sqlite").storage.trial(pkg["study"]["trial"]).number
    )
    assert set(pkg["parameters"]) == {"k_w", "c_w"}
    assert pkg["family"]["rig"]["virtual"]["k_w"] == pkg["parameters"]["k_w"]
    assert pkg["virtual_suspension"]["k_w"]["value"] == pkg["parameters"]["k_w"]
    c = pkg["controller"]
    assert c["sample_rate_hz"] == 2000.0 and c["gain"] == "robust"
    rb = pkg["robust_gain"]
    assert rb["success"] and rb["certificate"]["ok"] and rb["worst_case"]["stable"]
    assert np.allclose(c["k_e"], rb["k_e"]) and max(c["error_poles"]) < 0
    assert {"A_N", "B_Ni", "B_Nr", "A_P", "B_P"} <= set(c["continuous"])
    assert {"Phi_N", "Gam_Ni", "Gam_Nr", "Phi_M", "Gam_M"} <= set(c["discrete"])
    cert = pkg["certificate"]
    assert cert["ok"] and len(cert["vertices"]) == 3 and cert["max_spectral_radius"] < 1
    # the study's metrics were evaluated with the pole-placement gain: the certificate code
    # gives the same worst-case spectral radius for that gain
    from rpb_opt.export.package import certificate_section

    rcfg = trial_rig_config(Study.load(exported / "e.sqlite").cfg, pkg["parameters"])
    fam = RigLoopFamily.from_config(rcfg)
    pp = certificate_section(fam, rb["relative"], None)
    assert pp["max_spectral_radius"] == pytest.approx(
        pkg["study_metrics"]["spectral_radius_worst"], rel=1e-9
    )
    assert pkg["study_metrics_gain"] == "pole placement"
    # the expected metrics are those of the exported (robust) gain: the rig analysis with
    # that controller, assembled by analysis.rig (an independent path to the family's)
    em = pkg["expected_metrics"]
    assert em["gain"] == "robust" and em["stable"]
    ctrl = fam.controller(np.asarray(c["k_e"]))
    rc_, sim = rcfg.controller, rcfg.simulation
    loops = build_loops([rcfg.design_params()], None, rc_.poles, rc_.numerical_realisation,
                        rc_.feedforward_states, c["dt"], sim.delay_samples, ctrl)  # fmt: skip
    ref = analyse_batch([rcfg.design_params()], None, rcfg)  # pole placement
    var = rig_variances(loops, rcfg.simulation)
    np.testing.assert_allclose(em["e_rms"], var["e_rms"][0], rtol=1e-9)
    np.testing.assert_allclose(em["u_rms_noise"], var["u_rms_noise"][0], rtol=1e-9)
    assert em["spectral_radius"] == pytest.approx(
        float(np.abs(np.linalg.eigvals(loops.sampled.A[0])).max()), rel=1e-12
    )
    assert em["e_rms"][0] != pytest.approx(float(ref["e_rms"][0][0]), rel=1e-3)  # another gain
    assert pkg["certified_over"].startswith("uncertainty box (3 plant points, study)")
    assert pkg["provenance"]["packages"]["casadi"]
    rep = verify_package(exported / "pkg.json")
    assert rep["ok"], rep
    assert main(["export", "verify", str(exported / "pkg.json"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] and {c["name"] for c in out["checks"]} >= {
        "checksum",
        "controller",
        "c_code",
        "file rpb_dss.c",
    }


def test_tampering_is_detected(exported, tmp_path, capsys):
    pkg = json.loads((exported / "pkg.json").read_text())
    # a changed gain with the checksum recomputed: the re-derived controller disagrees
    pkg["controller"]["k_e"][0][0] *= 1.001
    from rpb_opt.export.package import content_checksum

    pkg["checksum"]["value"] = content_checksum(pkg)
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(pkg))
    assert main(["export", "verify", str(f)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "controller.k_e" in err
    # with --json: one JSON object, the verification report with the error and exit code
    assert main(["export", "verify", str(f), "--json"]) == 2
    out = capsys.readouterr()
    rep = json.loads(out.out)  # fails on a second object after the first
    assert rep["ok"] is False and rep["exit_code"] == 2 and rep["error"] == out.err.strip()
    failed = [c["name"] for c in rep["checks"] if not c["ok"]]
    assert failed[0] == "controller" and all(f"{c} (" in rep["error"] for c in failed)
    assert "controller.k_e" in [c for c in rep["checks"] if not c["ok"]][0]["detail"]
    # a changed metric without a new checksum
    pkg = json.loads((exported / "pkg.json").read_text())
    pkg["expected_metrics"]["e_rms"][0] *= 0.5
    f.write_text(json.dumps(pkg))
    assert main(["export", "verify", str(f)]) == 2
    assert "checksum" in capsys.readouterr().err
    # ... and with the checksum recomputed: the recomputed metrics disagree
    assert "expected_metrics" in _one_line(capsys, ["export", "verify", str(_resealed(pkg, f))])
    # an edited parameter (checksum recomputed): the family's config disagrees
    pkg = json.loads((exported / "pkg.json").read_text())
    pkg["parameters"]["k_w"] *= 1.0 + 1e-9
    assert "parameters" in _one_line(capsys, ["export", "verify", str(_resealed(pkg, f))])
    # a robust gain changed by 1e-7 relative, and a 50 % change of the smallest entry of
    # Phi_N (entry-wise comparison against each entry's own magnitude)
    pkg = json.loads((exported / "pkg.json").read_text())
    pkg["controller"]["k_e"][1][1] *= 1.0 + 1e-7
    pkg["robust_gain"]["k_e"] = pkg["controller"]["k_e"]
    assert "controller.k_e" in _one_line(capsys, ["export", "verify", str(_resealed(pkg, f))])
    pkg = json.loads((exported / "pkg.json").read_text())
    phi = np.asarray(pkg["controller"]["discrete"]["Phi_N"])
    nz = np.abs(phi) > 0
    i, j = np.unravel_index(np.argmin(np.where(nz, np.abs(phi), np.inf)), phi.shape)
    pkg["controller"]["discrete"]["Phi_N"][i][j] *= 1.5
    assert "Phi_N" in _one_line(capsys, ["export", "verify", str(_resealed(pkg, f))])


def test_yaml_package_round_trips(exported, tmp_path):
    rc = main(["study", "export", str(exported / "e.sqlite"), "--trial", "3", "--out",
               str(tmp_path / "p.yaml")])  # fmt: skip
    assert rc == 0
    pkg = yaml.safe_load((tmp_path / "p.yaml").read_text())
    assert pkg["study"]["trial"] == 3
    assert verify_package(tmp_path / "p.yaml")["ok"]
    assert not list(tmp_path.glob(".*.tmp"))


def _resealed(pkg, f):
    from rpb_opt.export.package import content_checksum

    pkg["checksum"]["value"] = content_checksum(pkg)
    f.write_text(json.dumps(pkg))
    return f


def test_c_source_tampering_is_detected_by_compiling(exported, tmp_path, capsys):
    assert shutil.which("gcc") or shutil.which("cc"), "compiled-C tests need gcc or cc"
    base = json.loads((exported / "pkg.json").read_text())
    rep = verify_package(exported / "pkg.json")
    cc = {c["name"]: c for c in rep["checks"]}["c_compiled"]
    assert cc["ok"] and "relative difference" in cc["detail"]
    # one constant of the step changed, CasADi version forged (no text comparison), resealed
    pkg = json.loads(json.dumps(base))
    src = pkg["c_code"]["source"]
    const = f"{base['controller']['k_e'][0][0]:.16e}"
    assert const in src
    pkg["c_code"]["source"] = src.replace(
        const, f"{base['controller']['k_e'][0][0] * 1.0001:.16e}", 1
    )
    pkg["c_code"]["casadi_version"] = "0.0.0"
    f = _resealed(pkg, tmp_path / "const.json")
    rep = verify_package(f)
    checks = {c["name"]: c for c in rep["checks"]}
    assert not rep["ok"] and not checks["c_compiled"]["ok"] and checks["checksum"]["ok"]
    assert "c_compiled" in _one_line(capsys, ["export", "verify", str(f)])
    # appended code: the regenerated text differs
    pkg = json.loads(json.dumps(base))
    pkg["c_code"]["source"] += "\nint rpb_dss_extra(void) { return 1; }\n"
    f = _resealed(pkg, tmp_path / "append.json")
    checks = {c["name"]: c for c in verify_package(f)["checks"]}
    assert checks["c_compiled"]["ok"] and not checks["c_code"]["ok"]
    # --no-compile skips only the compiled check
    assert main(["export", "verify", str(exported / "pkg.json"), "--no-compile"]) == 0


def _one_line(capsys, argv, code: int = 2) -> str:
    assert main(argv) == code
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_malformed_packages_are_one_line_errors(exported, tmp_path, capsys):
    base = json.loads((exported / "pkg.json").read_text())
    (tmp_path / "bin.json").write_bytes(bytes(range(256)) * 4)
    assert "not a readable package" in _one_line(
        capsys, ["export", "verify", str(tmp_path / "bin.json")]
    )
    cases = {
        "checksum": lambda p: p.__setitem__("checksum", "abc"),
        "controller": lambda p: p.pop("controller"),
        "robust_gain": lambda p: p.__setitem__("robust_gain", None),
        "controller.k_e": lambda p: p["controller"].__setitem__("k_e", [[1.0]]),
        "c_code.name": lambda p: p["c_code"].__setitem__("name", "x; rm -rf /"),
    }
    for word, edit in cases.items():
        pkg = json.loads(json.dumps(base))
        edit(pkg)
        f = tmp_path / "m.json"
        f.write_text(json.dumps(pkg))
        assert word in _one_line(capsys, ["export", "verify", str(f)]), word


def test_certificate_uses_the_configured_plant():
    from rpb_opt.config.base import validate
    from rpb_opt.config.rig import RigConfig
    from rpb_opt.export.package import certificate_section

    base = {"simulation": {"sample_rate_hz": 2000.0}, "analysis": {"n_freq": 20}}
    r0 = validate(RigConfig, base)
    ke = r0.design_params()
    rc = validate(
        RigConfig, {**base, "plant": {"k_e1": 1.3 * ke["k_e1"], "k_e2": 1.3 * ke["k_e2"]}}
    )
    cert = certificate_section(RigLoopFamily.from_config(rc), {})
    # reference: the study's evaluator of the same rig config (design model controller,
    # configured plant), which is what the worst-case metrics use
    from rpb_opt.models.rig import param_vector

    P, Q = param_vector(rc.design_params())[None], param_vector(rc.plant_params())[None]
    rho = float(analyse_batch(P, Q, rc, ("stability",))["spectral_radius"][0])
    assert rho > 1.0 and cert["max_spectral_radius"] == pytest.approx(rho, rel=1e-9)
    assert not cert["ok"] and cert["plant_mismatch"]
    assert certificate_section(RigLoopFamily.from_config(r0), {})["ok"]


def test_failed_certificate_is_refused_or_marked(tmp_path, capsys):
    data = {
        **CFG,
        "name": "uncert",
        "design": {"kind": "grid", "levels": 2},
        "space": [{"name": "k_w", "targets": "rig.virtual.k_w", "low": 3e5, "high": 8e5}],
        "uncertainty": {"relative": {"k_e1": 0.3, "k_e2": 0.3}},
        "record": [],
    }
    run_study(load_study_config(data=data), tmp_path / "u.sqlite", executor=SerialExecutor())
    out = tmp_path / "u.json"
    err = _one_line(  # a computed negative result: exit code 1
        capsys,
        ["study", "export", str(tmp_path / "u.sqlite"), "--trial", "1", "--out", str(out)],
        1,
    )
    assert "certificate" in err and "--allow-uncertified" in err and not out.exists()
    assert (
        main(
            [
                "study",
                "export",
                str(tmp_path / "u.sqlite"),
                "--trial",
                "1",
                "--out",
                str(out),
                "--allow-uncertified",
            ]
        )
        == 0
    )
    assert "UNCERTIFIED" in capsys.readouterr().out
    pkg = load_package(out)
    assert pkg["certified"] is False and not pkg["certificate"]["ok"]
    assert pkg["certificate"]["max_spectral_radius"] > 1.0
    rep = verify_package(out)
    cert = {c["name"]: c for c in rep["checks"]}["certificate"]
    assert not rep["ok"] and not cert["ok"] and "FAILS" in cert["detail"]
    # verifying the honest uncertified package: its loop is not certified stable (exit 1)
    assert "certificate" in _one_line(capsys, ["export", "verify", str(out)], 1)
    # marking the package certified (resealed) does not help: the recomputation disagrees
    pkg["certified"] = True
    pkg["certificate"]["ok"] = True
    f = _resealed(pkg, tmp_path / "forged.json")
    assert "certificate" in _one_line(capsys, ["export", "verify", str(f)])
