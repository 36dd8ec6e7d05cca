"""Fault injection on the command line: a failed write keeps the old file, a bad argument or an
unwritable folder fails in one line before any work, nothing hangs, Ctrl-C ends in one line.

Each test injects one fault found by probing the quick profile (a full disk, a read-only build
folder, an extreme split share, a missing reference, an out-of-range setting, Ctrl-C during
``reproduce``) and checks what the user sees: one line on stderr (``error: ...`` or
``interrupted: ...``), a non-zero exit status, no traceback, and no file lost or left half-written.
"""

from __future__ import annotations

import builtins
import errno
import io
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from ems_core import outputs, paths
from ems_core.beyond import traces
from ems_core.cli import main
from ems_core.profiles import ScenarioSizes
from ems_core.scenarios import make_sets
from ems_core.station import default_station

#: room a full disk leaves a file: the size the probe's truncated station files had
ROOM_BYTES = 4096


# -- a full disk ------------------------------------------------------------------------------------


class _FullDisk:
    """A file on a full disk: its first ``room`` bytes (characters, in text mode) are written, then
    every write raises ``OSError(ENOSPC)``, as ``write(2)`` does once the file system is full."""

    def __init__(self, f, room: int):
        self._f, self._room = f, room

    def write(self, data):
        if len(data) > self._room:
            self._f.write(data[: self._room])
            self._room = 0
            self._f.flush()
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self._room -= len(data)
        return self._f.write(data)

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._f.close()


@pytest.fixture
def full_disk(monkeypatch):
    """``full_disk(folder, only="")``: from now on, every file opened for writing under ``folder``
    (whose name contains ``only``) is on a full disk. Patches ``open`` itself (``builtins.open``,
    ``io.open``: what ``Path.write_text``, ``gzip`` and ``zipfile`` call), so that it holds for any
    writer, old or new."""
    real_open = builtins.open

    def arm(folder: Path, only: str = "", room: int = ROOM_BYTES):
        folder = Path(folder).resolve()

        def fake_open(file, mode="r", *args, **kw):
            f = real_open(file, mode, *args, **kw)
            if (isinstance(file, (str, os.PathLike)) and set(mode) & set("wxa+") and only in _written_name(file)
                    and Path(file).resolve().is_relative_to(folder)):
                return _FullDisk(f, room)
            return f

        monkeypatch.setattr(builtins, "open", fake_open)
        monkeypatch.setattr(io, "open", fake_open)

    return arm


def _written_name(file) -> str:
    """The name of the file a write is for: a temporary (``NAME.tmp-HOST-PID.SUFFIX``) stands for ``NAME.SUFFIX``."""
    return re.sub(r"\.tmp-[A-Za-z0-9-]+-\d+", "", Path(file).name)


def _snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (hidden and temporary ones too), by relative path."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0]


def test_the_atomic_writer_keeps_the_old_file_on_a_full_disk(tmp_path, full_disk):
    path = tmp_path / "table.md"
    path.write_text("old\n" * 2000)
    path.chmod(0o640)
    before = _snapshot(tmp_path)
    full_disk(tmp_path)
    with pytest.raises(OSError) as e:
        outputs.write_text(path, "new\n" * 3000)
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(path)  # names the user's file, not a temporary
    assert _snapshot(tmp_path) == before  # byte for byte, and no temporary left


def test_a_replaced_file_keeps_its_permissions_and_nothing_else_is_left(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("old")
    path.chmod(0o640)
    outputs.write_text(path, "new")
    assert path.read_text() == "new" and path.stat().st_mode & 0o777 == 0o640
    assert [p.name for p in tmp_path.iterdir()] == ["s.toml"]


@pytest.mark.parametrize("complete", [False, True])
def test_station_new_force_on_a_full_disk_keeps_the_old_file(tmp_path, full_disk, capsys, complete):
    path = tmp_path / "mine.toml"
    assert main(["station", "new", str(path)]) == 0
    path.write_text(path.read_text() + "# my own notes, which a truncated copy would lose\n")
    before = _snapshot(tmp_path)
    capsys.readouterr()
    full_disk(tmp_path)
    assert main(["station", "new", "--force", *(["--complete"] if complete else []), str(path)]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert str(path) in line and "No space left on device" in line and "unchanged" in line
    assert _snapshot(tmp_path) == before
    assert main(["station", "check", str(path)]) == 0  # still the user's whole, valid file


def test_calibrate_out_same_force_on_a_full_disk_keeps_the_old_file(tmp_path, full_disk, capsys):
    path = tmp_path / "station.toml"
    default_station().to_toml(path)
    before = _snapshot(tmp_path)
    full_disk(tmp_path)
    assert main(["calibrate", "--station", str(path), "--out", str(path), "--force"]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert str(path) in line and "No space left" in line
    assert _snapshot(tmp_path) == before


def _trace_file(tmp_path: Path) -> Path:
    opt, _ = make_sets(default_station(), ScenarioSizes(n_optimization=24, n_assessment=2, n_atoms=4, seed=3))
    return traces.write_traces(opt, tmp_path / "trace.csv")


@pytest.mark.parametrize("failing", ["optimization.npz", "assessment.npz", "import.json"])
def test_scenarios_import_force_on_a_full_disk_keeps_the_old_sets(tmp_path, full_disk, capsys, failing):
    csv, out = _trace_file(tmp_path), tmp_path / "sets"
    assert main(["scenarios", "import", str(csv), "--out", str(out), "--profile", "quick", "--seed", "1"]) == 0
    before = _snapshot(out)
    capsys.readouterr()
    full_disk(out, only=failing, room=256)  # the other files of the set are written: they must not replace theirs either
    assert main(["scenarios", "import", str(csv), "--out", str(out), "--profile", "quick", "--seed", "2", "--force"]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert failing in line and "No space left" in line
    assert _snapshot(out) == before  # the three files as they were, no staging folder, no temporary


def test_policy_export_on_a_full_disk_keeps_the_old_file(tmp_path, full_disk):
    from ems_core import laws
    from ems_core.beyond import policy_file
    from ems_core.profiles import SdpGrid
    from ems_core.sdp import SdpoPolicy, make_grids, solve_cached

    st = default_station()
    opt, _ = make_sets(st, ScenarioSizes(n_optimization=40, n_assessment=2, n_atoms=3, seed=9))
    grids = make_grids(st, SdpGrid(n_soc=4, n_pm10=4, n_w=3, n_ub=3, n_ub_online=5))
    policy = SdpoPolicy(solve_cached(st, grids, laws.kmeans_law(opt, 3), "sdpo", cache_dir=None), st,
                        laws.fit_for_optimizers(opt))
    path = policy_file.export_policy(policy, tmp_path / "p.npz", station=st, built_from={"n": 1})
    before = _snapshot(tmp_path)
    full_disk(tmp_path)
    with pytest.raises(OSError) as e:
        policy_file.export_policy(policy, path, station=st, built_from={"n": 2})
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(path)
    assert _snapshot(tmp_path) == before


# -- a split share close to 0 or 1 --------------------------------------------------------------------


@pytest.fixture
def counted_splits(monkeypatch):
    """Stops any loop over day counts after 10,000 evaluations of the split rule (a day at a time, a
    share of 1e-12 took 5·10^11): a regression fails here at once instead of hanging the run."""
    real, calls = traces.n_assessment_days, [0]

    def counted(n, share):
        calls[0] += 1
        if calls[0] > 10_000:
            raise AssertionError(f"the split rule evaluated more than 10,000 times (n = {n}, share = {share})")
        return real(n, share)

    monkeypatch.setattr(traces, "n_assessment_days", counted)
    return calls


def _fits(n, k, share):
    a = traces.n_assessment_days(n, share)
    return a >= 1 and n - a >= k


@pytest.mark.parametrize("k", [1, 4, 8, 20])
@pytest.mark.parametrize("share", [1e-12, 1e-6, 0.01, 0.25, 0.5, 0.75, 0.99, 0.999999, 0.99999999])
def test_minimum_days_is_the_fewest_days_that_fit_and_returns_at_once(k, share, counted_splits):
    need = traces.minimum_days(k, share)
    assert counted_splits[0] <= 2 * 56  # two bisections of at most 54 steps, and their end checks
    assert _fits(need, k, share) and not _fits(need - 1, k, share)  # the definition: it fits, one day fewer does not
    if need < 5_000:  # the old rule, one day at a time, where that is quick
        assert need == next(n for n in range(1, 5_000) if _fits(n, k, share))


@pytest.mark.parametrize("share", [5e-324, 1 - 2**-53])
def test_a_share_no_file_can_meet_has_a_bounded_answer(share, counted_splits):
    assert traces.minimum_days(8, share) == traces.MAX_DAYS + 1


@pytest.mark.parametrize("share, split", [("1e-12", "0 assessment and 24 optimization"),
                                          ("0.99999999", "24 assessment and 0 optimization"),
                                          ("0.9", "22 assessment and 2 optimization")])
def test_scenarios_import_refuses_a_share_that_empties_a_set_in_one_line(tmp_path, capsys, counted_splits, share, split):
    csv, out = _trace_file(tmp_path), tmp_path / "sets"  # 24 days; the quick profile's K = 8
    assert main(["scenarios", "import", str(csv), "--out", str(out), "--profile", "quick",
                 "--assessment-share", share]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert f"an assessment share of {float(share)} splits them into {split} day(s)" in line
    assert "K = 8" in line and "(with 24 days, a share from 0.0417 to 0.667 works)" in line
    assert not out.exists()


# -- a subset of strategies without the reference ------------------------------------------------------


@pytest.fixture
def own_build_dir(tmp_path, monkeypatch):
    """A build folder of the test's own: no cached chunk or report of another test is in it."""
    build = tmp_path / "build"
    build.mkdir()
    monkeypatch.setattr(paths, "BUILD_DIR", build)
    monkeypatch.setenv("EMS_SUBWAY_BUILD_DIR", str(build))
    return build


@pytest.fixture
def tiny_assessment(monkeypatch, own_build_dir):
    """`assess` on 6 sealed scenarios with λ given, in a build folder of its own: the λ sweep and the
    profile's sets are replaced (they are not what these tests are about), what follows them runs as it
    does for a user."""
    from ems_core import experiment, scenarios, tuning

    st = default_station()
    sets = make_sets(st, ScenarioSizes(n_optimization=10, n_assessment=6, n_atoms=2, seed=5))
    choice = tuning.LambdaChoice(pm10_price=st.objective.pm10_price_eur_m3_per_ug, reference_mean_pm10_ugm3=0.0,
                                 target_mean_pm10_ugm3=0.0, strategy="greedy", n_scenarios=10,
                                 sweep=[{"pm10_price": st.objective.pm10_price_eur_m3_per_ug}])
    monkeypatch.setattr(experiment, "tuned_station", lambda profile, station=None, **kw: (station or st, choice))
    monkeypatch.setattr(scenarios, "load_or_make_sets", lambda station, profile: sets)
    return sets


def test_assess_a_subset_without_the_reference_adds_it_and_says_so(tiny_assessment, capfd):
    import json

    from ems_core import experiment
    from ems_core.profiles import QUICK

    assert main(["assess", "--strategies", "greedy", "--executor", "serial"]) == 0
    out, err = capfd.readouterr()  # progress notes go to the terminal's descriptor 2 (ems_core.progress)
    assert "adding the reference" in err and "Traceback" not in err
    assert "| Reference |" in out and "| Greedy |" in out
    folder, _ = experiment.output_dirs(QUICK, None, ["reference", "greedy"])
    assert "it was added, since every saving is measured against it" in (folder / "results.md").read_text()
    results = json.loads((folder / "results.json").read_text())
    assert list(results["strategies"]) == ["Reference", "Greedy"] and results["meta"]["reference_added"] is True


def test_the_help_says_the_reference_is_added(capsys):
    with pytest.raises(SystemExit):
        main(["assess", "--help"])
    assert "the reference is added if missing" in " ".join(capsys.readouterr().out.split())


# -- a setting outside what it may be ----------------------------------------------------------------


@pytest.fixture
def nothing_runs(monkeypatch):
    """The assessment's entry point, the λ sweep and the sets fail the test if reached."""
    from ems_core import experiment, scenarios, tuning

    def reached(*a, **k):
        raise AssertionError("work started before the arguments were checked")

    for mod, name in [(experiment, "run"), (experiment, "tuned_station"), (tuning, "tuned_station"),
                      (scenarios, "load_or_make_sets")]:
        monkeypatch.setattr(mod, name, reached)


@pytest.mark.parametrize(
    "setting, says",
    [
        # the six the probe found, each a ValueError traceback after 3-9 s of work
        ("assess.chunk_size=0", "assess.chunk_size must be a whole number ≥ 1, got 0"),
        ("scenarios.n_assessment=0", "scenarios.n_assessment must be a whole number ≥ 1, got 0"),
        ("sdp.n_soc=1", "sdp.n_soc must be a whole number ≥ 2, got 1"),
        ("mpc.solver=nonexistent", "mpc.solver must be one of enum-dp, pulp-highs, cbc, got 'nonexistent'"),
        ("mpc.solver=highs", "mpc.solver must be one of enum-dp, pulp-highs, cbc, got 'highs'"),  # deleted in issue 18
        ("mpc.horizon_steps=0", "mpc.horizon_steps must be a whole number ≥ 1, got 0"),
        ("scenarios.seed=-1", "scenarios.seed must be a whole number ≥ 0, got -1"),
        # and more of the same kinds
        ("scenarios.n_optimization=0", "scenarios.n_optimization must be a whole number ≥ 1, got 0"),
        ("scenarios.n_atoms=0", "scenarios.n_atoms must be a whole number ≥ 1, got 0"),
        ("scenarios.n_atoms=501", "scenarios.n_atoms = 501 must be ≤ scenarios.n_optimization = 500"),
        ("sdp.n_pm10=-3", "sdp.n_pm10 must be a whole number ≥ 2, got -3"),
        ("sdp.n_w=1", "sdp.n_w must be a whole number ≥ 2, got 1"),
        ("sdp.n_ub=0", "sdp.n_ub must be a whole number ≥ 2, got 0"),
        ("sdp.n_ub_online=1", "sdp.n_ub_online must be a whole number ≥ 2, got 1"),
        ("mpc.horizon_steps=3", "mpc.replan_steps = 5 must be ≤ mpc.horizon_steps = 3"),
        ("mpc.replan_steps=0", "mpc.replan_steps must be a whole number ≥ 1, got 0"),
        ("mpc.time_limit_s=0", "mpc.time_limit_s must be a finite number > 0 (seconds), got 0.0"),
        ("mpc.time_limit_s=nan", "mpc.time_limit_s must be a finite number > 0 (seconds), got nan"),
        ("mpc.time_limit_s=inf", "mpc.time_limit_s must be a finite number > 0 (seconds), got inf"),
        ("mpc.mip_gap=-1e-3", "mpc.mip_gap must be a number in [0, 1), got -0.001"),
        ("mpc.mip_gap=1", "mpc.mip_gap must be a number in [0, 1), got 1.0"),
        ("mpc.ventilation_block_steps=0", "mpc.ventilation_block_steps must be a whole number ≥ 1, got 0"),
        ("scenarios.imported_dir=/tmp", "scenarios.imported_dir is set by --scenarios DIR"),
        ("assess.chunk_size=2.5", "assess.chunk_size expects a int, got '2.5'"),
    ],
)
def test_a_setting_out_of_range_fails_in_one_line_before_any_work(setting, says, nothing_runs, capsys):
    t0 = time.perf_counter()
    assert main(["assess", "--set", setting]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert says in line
    assert time.perf_counter() - t0 < 2.0  # nothing ran: the probe saw 3-9 s of work before the traceback


def test_the_shipped_profiles_pass_their_own_rules():
    from ems_core.profiles import PROFILES, profile_problems

    assert {name: profile_problems(p) for name, p in PROFILES.items()} == {name: [] for name in PROFILES}


def test_the_mpc_reads_the_solver_list_the_profile_checks():
    from ems_core.mpc import controller
    from ems_core.profiles import MPC_SOLVERS

    assert controller.SOLVERS is MPC_SOLVERS
    for name in MPC_SOLVERS:
        controller.make_solver(name, time_limit_s=1.0, mip_gap=1e-3)


def test_the_entry_point_reports_a_bad_setting_without_a_traceback(tmp_path):
    env = {**os.environ, "EMS_SUBWAY_BUILD_DIR": str(tmp_path)}
    out = subprocess.run([sys.executable, "-m", "ems_core", "assess", "--set", "sdp.n_soc=1"], capture_output=True,
                         text=True, env=env, timeout=120)
    assert out.returncode == 2
    assert _one_error_line(out.stderr) == "error: --set sdp.n_soc=1: sdp.n_soc must be a whole number ≥ 2, got 1"
    assert not [p for p in tmp_path.rglob("*") if p.is_file()]


# -- a folder that cannot be written, a disk that fills up mid-run ---------------------------------------


@pytest.fixture
def read_only(monkeypatch):
    """``read_only(folder)``: ``folder`` refuses writes. chmod where that binds; as root (where it does not,
    and the tests may run as root in a container), ``os.access`` says no for it and what is under it, which
    is what ``outputs.check_writable`` asks first."""
    made = []
    real_access = os.access

    def arm(folder: Path):
        folder.mkdir(parents=True, exist_ok=True)
        folder.chmod(0o500)
        made.append(folder)
        if os.geteuid() == 0:
            monkeypatch.setattr(os, "access", lambda p, mode, **kw: False if Path(p).resolve().is_relative_to(
                folder.resolve()) and mode & os.W_OK else real_access(p, mode, **kw))

    yield arm
    for folder in made:
        folder.chmod(0o700)


@pytest.fixture
def no_work(monkeypatch):
    """The work of `assess` after its checks (the λ sweep, the sets) fails the test if reached."""
    from ems_core import experiment, scenarios

    def reached(*a, **k):
        raise AssertionError("work started before the output folders were checked")

    monkeypatch.setattr(experiment, "tuned_station", reached)
    monkeypatch.setattr(scenarios, "load_or_make_sets", reached)


@pytest.mark.parametrize("which", ["build", "cache", "chunks", "report"])
def test_an_unwritable_output_folder_fails_in_one_line_before_any_work(which, own_build_dir, read_only, no_work, capsys):
    from ems_core import experiment
    from ems_core.profiles import QUICK

    report = experiment.output_dirs(QUICK, None, ["reference", "greedy"])[0]
    folder = {"build": own_build_dir, "cache": own_build_dir / "cache" / "quick" / "sdp",
              "chunks": own_build_dir / "cache" / "quick" / "assess" / "0123abcd", "report": report}[which]
    read_only(folder)
    assert main(["assess", "--strategies", "greedy", "--executor", "serial"]) == 1
    line = _one_error_line(capsys.readouterr().err)
    named = own_build_dir / "cache" / "quick" / "scenarios" if which == "build" else folder  # the first one checked
    assert line.startswith(f"error: cannot write into {named} ("), line
    assert "EMS_SUBWAY_BUILD_DIR" in line


def test_a_full_disk_mid_run_names_the_chunk_keeps_those_written_and_resumes(tiny_assessment, monkeypatch, capsys):
    from ems_core import assess

    real, written = assess.write_chunk, []

    def full_after_one(path, header, arrays):
        if written:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(path, header, arrays)
        written.append(Path(path))

    monkeypatch.setattr(assess, "write_chunk", full_after_one)
    assert main(["assess", "--strategies", "greedy", "--executor", "serial"]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert "(No space left on device); the 1 of 2 chunks already written are kept in" in line
    assert "rerun the same command to resume" in line and line.startswith(f"error: cannot write {written[0].parent}/greedy_")
    assert written[0].is_file()

    again = []
    monkeypatch.setattr(assess, "write_chunk", lambda path, header, arrays: (again.append(path), real(path, header, arrays)))
    assert main(["assess", "--strategies", "greedy", "--executor", "serial"]) == 0
    assert len(again) == 1 and Path(again[0]).name.startswith("greedy_")  # resumed: the reference's chunk was kept


def test_a_chunk_write_error_crosses_a_process_pool_whole():
    import pickle

    from ems_core import assess

    e = pickle.loads(pickle.dumps(assess.ChunkWriteError(errno.ENOSPC, "No space left on device", "/b/c.npz")))
    assert type(e) is assess.ChunkWriteError and (e.errno, e.strerror, e.filename) == (28, "No space left on device", "/b/c.npz")


def test_a_full_disk_while_the_report_is_written_names_the_report_file(tiny_assessment, full_disk, capsys):
    from ems_core import experiment
    from ems_core.profiles import QUICK

    figures, exports = experiment.output_dirs(QUICK, None, ["reference", "greedy"])
    full_disk(exports, only="controls.npz", room=1024)
    assert main(["assess", "--strategies", "greedy", "--executor", "serial"]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith(f"error: cannot write {exports / 'controls.npz'}: No space left on device; what finished is cached")
    assert not (figures / "results.md").exists() and not [p for p in exports.rglob("*") if p.is_file()]  # none of the set


# -- Ctrl-C during reproduce ----------------------------------------------------------------------------

#: `python -m ems_core reproduce --profile quick` on the notebooks of a folder of the test's own
_REPRODUCE = textwrap.dedent(
    """
    import signal
    import sys
    # as in a terminal: a job started in the background of a non-interactive shell (CI)
    # inherits SIGINT ignored, and Python then keeps it ignored
    signal.signal(signal.SIGINT, signal.default_int_handler)
    from pathlib import Path
    from ems_core import cli, paths
    paths.NOTEBOOKS_DIR = Path(sys.argv[1])
    cli.KERNEL_STOP_GRACE_S = float(sys.argv[2])
    sys.exit(cli.main(["reproduce", "--profile", "quick"]))
    """
)
#: how long a test waits for a kernel to start and reach its cell, on a loaded machine
START_WITHIN_S = 120.0


def _notebook(path: Path, *sources: str) -> Path:
    import nbformat

    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("profile = 'quick'", metadata={"tags": ["parameters"]}),
                *(nbformat.v4.new_code_cell(s) for s in sources)]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(nb, path)
    return path


@pytest.mark.parametrize("presses, deaf", [(1, False), (2, False), (1, True)],
                         ids=["one press", "two presses", "a cell deaf to SIGINT"])
def test_ctrl_c_during_reproduce_ends_in_one_line_with_130_and_publishes_no_partial_copy(tmp_path, presses, deaf):
    import psutil

    nbs, build, started = tmp_path / "notebooks", tmp_path / "build", tmp_path / "started"
    nbs.mkdir()
    _notebook(nbs / "01_done.ipynb", "x = 1")
    _notebook(nbs / "02_long.ipynb", "import pathlib, signal, time\n"
              + ("signal.signal(signal.SIGINT, signal.SIG_IGN)  # as a compiled loop would\n" if deaf else "")
              + f"pathlib.Path({str(started)!r}).write_text('started')\ntime.sleep(300)")
    executed = build / "quick" / "notebooks"
    executed.mkdir(parents=True)
    (executed / "02_long.ipynb").write_text("{} a complete copy of an earlier run\n")
    before = (executed / "02_long.ipynb").read_bytes()

    proc = subprocess.Popen([sys.executable, "-c", _REPRODUCE, str(nbs), "1.0"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "EMS_SUBWAY_BUILD_DIR": str(build)})
    deadline = time.monotonic() + START_WITHIN_S
    while not started.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"the notebook did not start: {proc.communicate()[1][-2000:]}")
        time.sleep(0.1)
    children = psutil.Process(proc.pid).children(recursive=True)  # the kernel
    assert children
    for _ in range(presses):
        os.killpg(proc.pid, signal.SIGINT)  # the terminal sends it to the whole group
        time.sleep(0.3)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail(f"reproduce hung after {presses} Ctrl-C")
    assert proc.returncode == 130, err[-3000:]
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("interrupted: 02_long.ipynb did not finish (its executed copy is left as it was); "
                               "the 1 notebook(s) before it ran")
    assert lines[0].endswith("rerun the same command to resume")
    assert sorted(p.name for p in executed.iterdir()) == ["01_done.ipynb", "02_long.ipynb"]  # no partial copy
    assert (executed / "02_long.ipynb").read_bytes() == before
    gone, alive = psutil.wait_procs(children, timeout=10)
    assert not alive, "the kernel outlived the run"


def test_reproduce_publishes_finished_and_failed_notebooks_under_their_names(tmp_path, monkeypatch, capsys):
    import nbformat

    nbs, build = tmp_path / "notebooks", tmp_path / "build"
    nbs.mkdir()
    _notebook(nbs / "01_done.ipynb", "x = 1")
    _notebook(nbs / "02_fails.ipynb", "raise ValueError('on purpose')")
    monkeypatch.setattr(paths, "NOTEBOOKS_DIR", nbs)
    monkeypatch.setattr(paths, "BUILD_DIR", build)
    assert main(["reproduce", "--profile", "quick"]) == 1
    executed = build / "quick" / "notebooks"
    assert sorted(p.name for p in executed.iterdir()) == ["01_done.ipynb", "02_fails.ipynb"]
    done = nbformat.read(executed / "01_done.ipynb", as_version=4)
    assert done.metadata.papermill["output_path"] == str(executed / "01_done.ipynb")  # not the partial name
    assert "ValueError" in (executed / "02_fails.ipynb").read_text()
    assert f"executed copy with the traceback: {executed / '02_fails.ipynb'}" in capsys.readouterr().err


def test_reproduce_into_an_unwritable_build_folder_fails_in_one_line_before_any_kernel(own_build_dir, read_only,
                                                                                       monkeypatch, capsys):
    import papermill

    monkeypatch.setattr(papermill, "execute_notebook", lambda *a, **k: pytest.fail("a notebook ran"))
    read_only(own_build_dir)
    assert main(["reproduce", "--profile", "quick", "--only", "01"]) == 1
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith(f"error: cannot write into {own_build_dir}/quick")  # as root: .../quick/notebooks
