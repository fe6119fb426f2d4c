"""Bad input, command by command: one line on stderr naming the field or file, exit code 2,
no traceback, the same message as a JSON object on stdout with ``--json``, refused before any
work starts and leaving nothing behind (no half-written output, no deleted file, no -wal/-shm
next to a refused store)."""

from __future__ import annotations

import json
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from cli import main
from rpb_opt.search.executors import SerialExecutor
from rpb_opt.search.resolve import load_study_config
from rpb_opt.search.study import run_study

ROOT = Path(__file__).resolve().parents[2]
RIG = str(ROOT / "configs/rig/actlab_case1.yaml")
BOGIE = str(ROOT / "configs/bogie/rpb_default.yaml")
RPB = str(ROOT / "configs/rpb/rpb_50kmh.yaml")
ROBUST = str(ROOT / "configs/robust/actlab_case1.yaml")


def study_data(name: str = "tiny", **extra) -> dict:
    d = {
        "name": name,
        "models": {"rig": {"set": {"analysis.n_freq": 10}}},
        "space": [{"name": "k_w", "targets": "rig.virtual.k_w", "low": 1e5, "high": 8e5}],
        "design": {"kind": "sobol", "size": 4, "seed": 1},
        "objectives": [{"metric": "sync_error_rms"}],
        "optimiser": {"method": "none"},
        "execution": {"executor": "serial", "chunk_size": 4},
    }
    d.update(extra)
    return d


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    """Every bad file the table refers to, and one small finished study store."""
    d = tmp_path_factory.mktemp("bad")
    f: dict[str, Path] = {"dir": d}
    (d / "latin1.yaml").write_bytes(b"# caf\xe9\nrig:\n  m_w: 172.0\n")
    (d / "binary.yaml").write_bytes(bytes(range(256)) * 8)
    (d / "deep.yaml").write_text("rig: " + "[" * 5000 + "]" * 5000 + "\n")
    (d / "empty.yaml").write_text("")
    (d / "dup.yaml").write_text("rig:\n  m_w: 172.0\n  m_w: 180.0\n")
    (d / "huge_mass.yaml").write_text("rig:\n  m_w: 1.0e+308\n")
    (d / "big.yaml").write_bytes(b"# padding\n" * (1_700_000))
    (d / "bogie_bad_base.yaml").write_text("base: latin1_base.yaml\n")
    (d / "latin1_base.yaml").write_bytes(b"name: x # \xff\n")
    (d / "gain_dup.yaml").write_text("k_e: [[1, 0], [0, 1]]\nk_e: [[2, 0], [0, 2]]\n")
    (d / "gain_latin1.yaml").write_bytes(b"k_e: [[1, 0], [0, 1]] # \xe9\n")
    (d / "gain_huge.yaml").write_text("k_e: [[1e999, 0], [0, 1]]\n")
    (d / "a_file").write_text("not a folder\n")
    (d / "notes.yaml").write_text("my notes, not a study store\n")
    (d / "study.yaml").write_text(yaml.safe_dump(study_data()))
    ipopt = study_data("ipopt_not_smooth")  # a spectral radius: no smooth objective
    ipopt["objectives"] = [{"metric": "spectral_radius"}]
    ipopt["optimiser"] = {"method": "ipopt"}
    (d / "ipopt.yaml").write_text(yaml.safe_dump(ipopt))
    wal = d / "corrupt" / "wal_foreign.sqlite"  # someone else's database in WAL mode
    wal.parent.mkdir()
    c = sqlite3.connect(wal)
    c.execute("PRAGMA journal_mode=WAL")
    c.execute("CREATE TABLE t (x)")
    c.commit()
    c.close()
    f["wal_foreign"] = wal
    store = d / "good.sqlite"
    run_study(load_study_config(data=study_data()), store, executor=SerialExecutor())
    f["store"] = store
    for what, sql in {
        "bad_version": "UPDATE meta SET value = '99' WHERE key = 'schema_version'",
        "bad_params": "UPDATE trials SET params = '{not json' WHERE number = 0",
        "bad_config_json": "UPDATE meta SET value = '{\"name\": ' WHERE key = 'config'",
        "bad_config": 'UPDATE meta SET value = \'{"name": "x", "space": []}\' '
        "WHERE key = 'config'",
    }.items():
        p = d / "corrupt" / what / "s.sqlite"
        p.parent.mkdir(parents=True)
        shutil.copy(store, p)
        with sqlite3.connect(p) as c:
            c.execute(sql)
        c.close()
        f[what] = p
    return f


def _run(argv: list[str], capsys, json_flag: bool = True) -> str:
    rc = main([*argv, "--json"] if json_flag else argv)
    cap = capsys.readouterr()
    err = cap.err.strip()
    lines = err.splitlines()
    assert rc == 2, (rc, err)
    assert len(lines) == 1 and "Traceback" not in err, err
    if json_flag:
        assert json.loads(cap.out) == {"error": lines[0], "exit_code": 2}
    return lines[0]


D = "{dir}"
CASES = [
    # rig analyse: the file cannot be read
    (["rig", "analyse", f"{D}/latin1.yaml"], ["latin1.yaml", "line 1", "not UTF-8"]),
    (["rig", "analyse", f"{D}/binary.yaml"], ["binary.yaml", "not UTF-8"]),
    (["rig", "analyse", f"{D}/deep.yaml"], ["deep.yaml", "nested deeper"]),
    (["rig", "analyse", f"{D}/empty.yaml"], ["empty.yaml", "empty"]),
    (["rig", "analyse", f"{D}/dup.yaml"], ["dup.yaml", "line 3", "duplicate key 'm_w'"]),
    (["rig", "analyse", f"{D}/big.yaml"], ["big.yaml", "bytes long"]),
    (["rig", "analyse", D], ["is a directory"]),
    (["rig", "analyse", f"{D}/none.yaml"], ["does not exist"]),
    # rig analyse: finite but absurd values
    (["rig", "analyse", f"{D}/huge_mass.yaml"], ["rig.m_w", "1e+06 kg"]),
    (["rig", "analyse", RIG, "--set", "rig.m_w=1e-308"], ["rig.m_w", "plausible range"]),
    (["rig", "analyse", RIG, "--set", "controller.poles=[-1e308,-1e308]"], ["controller.poles"]),
    (["rig", "analyse", RIG, "--set", "simulation.sample_rate_hz=1e308"], ["sample_rate_hz"]),
    (["rig", "analyse", RIG, "--set", "simulation.duration_s=1e9"], ["simulation.duration_s"]),
    (["rig", "analyse", RIG, "--set", "simulation.duration_s=86400"], ["GB of memory"]),
    (["rig", "analyse", RIG, "--set", "rig.k_e1=1e308"], ["rig.k_e1", "N/m"]),
    (["rig", "analyse", RIG, "--set", "rig={a: 1, a: 2}"], ["duplicate key"]),
    (["rig", "analyse", RIG, "--set", "rig.m_w=" + "[" * 500], ["rig.m_w", "not a YAML value"]),
    # bogie stability
    (["bogie", "stability", BOGIE, "--set", "primary.long_stiffness=1e308"], ["long_stiffness"]),
    (["bogie", "stability", BOGIE, "--set", "wheel_rail.conicity=1e308"], ["conicity"]),
    (
        ["bogie", "stability", BOGIE, "--set", "analysis.speed_range_kmh=[20,1e308]"],
        ["speed_range_kmh[1]", "km/h"],
    ),  # fmt: skip
    (["bogie", "stability", BOGIE, "--set", "wheel.mass=1"], ["unknown key"]),
    (["bogie", "stability", BOGIE, "--figures", f"{D}/a_file"], ["--figures", "is a file"]),
    (["bogie", "stability", BOGIE, "--figures", f"{D}/a_file/sub"], ["--figures", "is a file"]),
    (["bogie", "stability", f"{D}/bogie_bad_base.yaml"], ["base", "latin1_base.yaml", "UTF-8"]),
    # rpb
    (["rpb", "analyse", RPB, "--set", "speed_kmh=1e308"], ["speed_kmh"]),
    (["rpb", "analyse", RPB, "--set", "bush.stiffness=1e-300"], ["bush.stiffness"]),
    (["rpb", "report", RPB, "--out", f"{D}/a_file"], ["--out", "is a file"]),
    # robust
    (["robust", "analyse", ROBUST, "--gain", f"{D}/gain_dup.yaml"], ["--gain", "duplicate"]),
    (["robust", "analyse", ROBUST, "--gain", f"{D}/gain_latin1.yaml"], ["--gain", "UTF-8"]),
    (["robust", "analyse", ROBUST, "--gain", f"{D}/gain_huge.yaml"], ["--gain", "finite"]),
    (["robust", "analyse", ROBUST, "--set", "monte_carlo.samples=0"], ["monte_carlo.samples"]),
    (["robust", "synth", ROBUST, "--out", D], ["--out", "is a directory"]),
    (["robust", "synth", ROBUST, "--out", f"{D}/a_file/ke.yaml"], ["--out", "is a file"]),
    (["robust", "synth", ROBUST, "--out", f"{D}/ke.txt"], ["--out", ".json, .yaml"]),
    # reproduce
    (["reproduce", "--out", f"{D}/a_file"], ["--out", "is a file"]),
    (["reproduce", "--out", f"{D}/a_file/x"], ["--out", "is a file"]),
    # study
    (["study", "run", f"{D}/study.yaml", "--workers", "0"], ["--workers", ">= 1"]),
    (["study", "run", f"{D}/study.yaml", "--workers", "-3"], ["--workers", ">= 1"]),
    (["study", "resume", "{store}", "--workers", "0"], ["--workers"]),
    (
        ["study", "run", f"{D}/study.yaml", "--store", f"{D}/notes.yaml", "--overwrite"],
        ["notes.yaml", "not a study store"],
    ),  # fmt: skip
    (["study", "run", f"{D}/study.yaml", "--store", D], ["--store", "is a directory"]),
    (
        ["study", "run", f"{D}/ipopt.yaml", "--store", f"{D}/ipopt.sqlite"],
        ["optimiser.method", "smooth"],
    ),  # fmt: skip
    (["study", "run", f"{D}/latin1.yaml"], ["latin1.yaml", "UTF-8"]),
    (["study", "show", "{store}", "--top", "-1"], ["--top", ">= 0"]),
    (["study", "show", "{bad_version}"], ["schema version 99"]),
    (["study", "show", "{bad_params}"], ["trial 0 params", "corrupted"]),
    (["study", "resume", "{bad_params}"], ["trial 0 params", "corrupted"]),
    (["study", "show", "{bad_config_json}"], ["meta.config", "corrupted"]),
    (["study", "resume", "{bad_config_json}"], ["meta.config", "corrupted"]),
    (["study", "show", "{bad_config}"], ["stored config is not valid", "space"]),
    (["study", "resume", "{bad_config}"], ["stored config is not valid"]),
    (["study", "show", f"{D}/notes.yaml"], ["not a study store"]),
    (["study", "show", "{wal_foreign}"], ["not a study store"]),
    (["study", "resume", "{wal_foreign}"], ["not a study store"]),
    (["study", "table", "{store}", "--out", D], ["--out", "format must be parquet or csv"]),
    (["study", "table", "{store}", "--out", f"{D}/t"], ["--out", "parquet or csv"]),
    (["study", "table", "{store}", "--out", f"{D}/a_file/t.csv"], ["--out", "is a file"]),
    (["study", "table", "{store}", "--out", f"{D}/dir.csv/"], ["--out", "is a directory"]),
    (["study", "plot", "{store}", "--out", f"{D}/a_file"], ["--out", "is a file"]),
    (
        ["study", "export", "{store}", "--c-dir", f"{D}/a_file", "--out", f"{D}/pkg.json"],
        ["--c-dir", "is a file"],
    ),  # fmt: skip
    (["study", "export", "{store}", "--out", D], ["--out", "is a directory"]),
    (["study", "export", "{store}", "--out", f"{D}/p.txt"], ["--out", ".json"]),
    (["study", "export", "{store}", "--out", f"{D}/a_file/p.json"], ["--out", "is a file"]),
]


def _subst(argv: list[str], files: dict[str, Path]) -> list[str]:
    out = []
    for a in argv:
        for k, v in files.items():
            a = a.replace("{" + k + "}", str(v))
        out.append(a)
    return out


def _ids(case) -> str:
    return " ".join(a if len(a) < 40 else a[-30:] for a in case[0])


@pytest.mark.parametrize("argv, needles", CASES, ids=[_ids(c) for c in CASES])
def test_bad_input_one_line_exit_2(files, capsys, argv, needles):
    line = _run(_subst(argv, files), capsys)
    for needle in needles:
        assert needle in line, line


def test_nothing_left_behind(files, capsys):
    """Refused commands wrote nothing, deleted nothing, and left no -wal/-shm or temporary
    files: the folder holds exactly the fixture's files after the whole table ran."""
    d = files["dir"]
    notes = (d / "notes.yaml").read_text()
    for argv, _ in CASES:
        main(_subst(argv, files))
    capsys.readouterr()
    assert (d / "notes.yaml").read_text() == notes
    assert not (d / "pkg.json").exists() and not (d / "ipopt.sqlite").exists()
    left = sorted(p.name for p in d.rglob("*") if p.name.endswith(("-wal", "-shm", ".tmp")))
    assert left == []
    assert not any(p.name.startswith(".") for p in d.rglob("*"))


def test_subprocess_errors_are_one_line(files):
    """The installed entry point behaves like cli.main: one line, exit 2, JSON on stdout."""
    for argv in (
        ["rig", "analyse", str(files["dir"] / "latin1.yaml"), "--json"],
        ["study", "show", str(files["bad_params"]), "--json"],
        ["study", "run", str(files["dir"] / "study.yaml"), "--workers", "-3", "--json"],
    ):
        p = subprocess.run([sys.executable, str(ROOT / "cli.py"), *argv], capture_output=True,
                           text=True, timeout=120)  # fmt: skip
        assert p.returncode == 2, p.stderr
        assert len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr
        assert json.loads(p.stdout)["error"] == p.stderr.strip()


def test_tables_are_whole_when_stdout_is_not_a_terminal(files):
    """Piped output (not a tty): rich tables are not cut to 80 columns."""
    p = subprocess.run(
        [sys.executable, str(ROOT / "cli.py"), "study", "show", str(files["store"])],
        capture_output=True, text=True, timeout=120, env={"PATH": "/usr/bin:/bin"},
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "…" not in p.stdout
    p = subprocess.run(
        [sys.executable, str(ROOT / "cli.py"), "rig", "analyse", RIG, "--set",
         "simulation.duration_s=10"],
        capture_output=True, text=True, timeout=300, env={"PATH": "/usr/bin:/bin"},
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "…" not in p.stdout and "spurious peaks [Hz]" in p.stdout
    assert "J1 delay [ms]" in p.stdout and "e rms [m]" in p.stdout  # units are not markup
    assert max(len(x) for x in p.stdout.splitlines()) > 80


def test_stable_over_range_is_a_result_not_bad_input(capsys):
    rc = main(["bogie", "stability", BOGIE, "--set", "wheel_rail.conicity=0.1", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["critical_speed_status"] == "stable over range"
    assert out["critical_speed_kmh"] == "inf"


def _singular(args):
    import numpy as np

    return np.linalg.solve(np.zeros((2, 2)), np.ones(2))


def _no_convergence(args):
    from scipy.optimize import brentq

    return brentq(lambda v: v**3 - 2.0, 0.0, 2.0, maxiter=1)


def _overflow(args):
    return float(10**400)


@pytest.mark.parametrize(
    "func, kind",
    [
        (_singular, "LinAlgError"),
        (_no_convergence, "RuntimeError"),
        (_overflow, "OverflowError"),
    ],  # fmt: skip
)
def test_numeric_failures_are_one_line_naming_the_inputs(capsys, func, kind):
    """A numeric failure inside the library (singular matrix, root search that does not
    converge, overflow) is one line naming the parameter set, exit 2, never a traceback."""
    import argparse

    from cli import run

    args = argparse.Namespace(func=func, config="cfg.yaml", overrides=["rig.m_w=1e-3"], json=True)
    assert run(args) == 2
    cap = capsys.readouterr()
    line = cap.err.strip()
    assert len(line.splitlines()) == 1 and kind in line
    assert "cfg.yaml --set rig.m_w=1e-3" in line and "numeric failure" in line
    assert json.loads(cap.out)["error"] == line


def test_programming_errors_are_not_hidden():
    """Only numeric failures are turned into one line: a bug still raises."""
    import argparse

    from cli import run

    def bug(args):
        return {}["missing"]

    with pytest.raises(KeyError):
        run(argparse.Namespace(func=bug, json=False))


def test_optimiser_progress_never_counts_past_its_total(tmp_path):
    """The optimiser phase's bar: its total is unknown (0) or never exceeded."""
    from collections import Counter

    from rpb_opt.search.study import ProgressHooks, Study

    data = study_data("progress", optimiser={"method": "differential_evolution", "popsize": 4,
                                             "generations": 2})  # fmt: skip
    study = Study.create(load_study_config(data=data), tmp_path / "p.sqlite")
    totals: dict[str, int] = {}
    counts: Counter[str] = Counter()
    phase = [""]

    def start(ph: str, total: int, done: int) -> None:
        phase[0], totals[ph], counts[ph] = ph, total, done

    def advance(n: int) -> None:
        counts[phase[0]] += n

    study.hooks = ProgressHooks(start, advance)
    try:
        study.run(SerialExecutor())
    finally:
        study.close()
    assert set(totals) == {"sweep", "optimise"} and counts["optimise"] > 0
    for ph, total in totals.items():
        assert total == 0 or counts[ph] <= total, (ph, counts[ph], total)
    assert counts["sweep"] == totals["sweep"] == 4


def test_interrupted_study_run_exits_3_and_names_resume(tmp_path):
    """Ctrl-C (SIGINT) during `study run`: one line telling how to resume, exit code 3."""
    import signal
    import time

    data = study_data("interrupt", design={"kind": "sobol", "size": 16384, "seed": 1})
    data["execution"]["chunk_size"] = 8
    cfg = tmp_path / "i.yaml"
    cfg.write_text(yaml.safe_dump(data))
    store = tmp_path / "i.sqlite"
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "cli.py"), "study", "run", str(cfg), "--store", str(store),
         "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
    )  # fmt: skip
    t0, n = time.time(), 0
    while time.time() - t0 < 120 and proc.poll() is None and n < 16:
        time.sleep(0.1)
        if store.exists():
            try:
                with sqlite3.connect(store, timeout=1) as c:
                    n = c.execute("SELECT COUNT(*) FROM trials").fetchone()[0]
            except sqlite3.OperationalError:
                continue
    assert proc.poll() is None, "the run ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 3, err
    lines = err.strip().splitlines()
    # the time estimate, announced before the work started, then the one line of the stop
    assert lines[0].startswith("rpb-opt: estimated run time about"), err
    lines = lines[1:]
    assert len(lines) == 1 and f"rpb-opt study resume {store}" in lines[0], err


def test_resume_of_a_corrupted_store_prints_only_its_line(files, capsys):
    """Without --json the progress bar is on; a run refused before its first phase prints
    no empty bar line before its error."""
    assert main(["study", "resume", str(files["bad_params"])]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("rpb-opt: ") and "trial 0 params" in err, err
