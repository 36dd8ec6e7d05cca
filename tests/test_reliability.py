"""Fault injection: caches never serve what they were not asked for, runs stop cleanly.

Each test reproduces one way a cached or reported number could go stale or be
lost (a code change, a swapped or short chunk, a dropped override, a worker
count, a damaged file, an interrupted or killed run, a failed write), and
checks that the project recomputes, refuses or cleans up instead.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import types
from pathlib import Path

import numpy as np
import pytest

from ems_core import assess, experiment, fingerprint, outputs, paths, report, scenarios, tuning
from ems_core.profiles import PAPER, QUICK, with_overrides
from ems_core.station import default_station

#: a stopped run must be gone within this many seconds: the pool's terminate-then-kill
#: wait (2 s) plus the workers' parent watch period (1 s), with room for a loaded machine
STOP_WITHIN_S = 15.0
#: how long a test waits for a background run to reach its first cached chunk
START_WITHIN_S = 120.0


@pytest.fixture(scope="module")
def station():
    return default_station()


@pytest.fixture(scope="module")
def braking(station):
    rng = np.random.default_rng(7)
    return rng.gamma(2.0, 1.5, (12, station.n_steps + 1)) * (station.inputs.trains_per_h > 0)


def _greedy(station, braking, root, **kw):
    kw.setdefault("chunk_size", 4)
    return assess.assess(station, QUICK, braking, ["greedy"], executor="serial", cache_root=root, progress=False, **kw)


def test_the_build_folder_of_the_tests_is_not_the_projects():
    assert not paths.cache_dir("quick").is_relative_to(paths.PROJECT_DIR / "build")
    assert os.environ["EMS_SUBWAY_BUILD_DIR"] == str(paths.BUILD_DIR)


# -- keys: code and settings ---------------------------------------------------------------


def test_the_code_closure_follows_imports_and_stops_at_what_cannot_run():
    greedy = fingerprint.module_closure("ems_core.policies")
    assert {"ems_core.policies", "ems_core.dynamics", "ems_core.station"} <= set(greedy)
    assert "ems_core.report" not in greedy and "ems_core.mpc" not in greedy
    # function-level (lazy) imports count: the SDP builder reaches the scenario generator that way
    assert "ems_core.scenarios" in fingerprint.module_closure("ems_core.sdp.build")


_PROBE = textwrap.dedent(
    """
    import numpy as np
    from ems_core import assess
    from ems_core.cli import interrupted
    from ems_core.profiles import QUICK
    from ems_core.station import default_station
    st = default_station()
    w = np.random.default_rng(7).gamma(2.0, 1.5, (4, st.n_steps + 1)) * (st.inputs.trains_per_h > 0)
    r = assess.assess(st, QUICK, w, ["greedy"], executor="serial", progress=False)
    print(repr(float(r.metrics["greedy"]["cost_eur"].sum())))
    """
)


def _probe(tree: Path, build: Path) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree), "EMS_SUBWAY_BUILD_DIR": str(build)}
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, cwd=tree, capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_a_code_change_recomputes_the_cached_chunks(tmp_path):
    """The issue's probe: make the greedy rule idle the battery; the cached cost must not survive."""
    tree = tmp_path / "tree"
    shutil.copytree(paths.PACKAGE_DIR, tree / "ems_core", ignore=shutil.ignore_patterns("__pycache__"))
    build = tmp_path / "build"
    before = _probe(tree, build)
    src = tree / "ems_core" / "policies.py"
    text = src.read_text()
    line = "    return u, mode\n"  # the end of greedy_decision, the compiled greedy rule
    assert text.count(line) == 1
    src.write_text(text.replace(line, "    return 0.0, mode\n"))
    after = _probe(tree, build)  # same cache folder
    fresh = _probe(tree, tmp_path / "fresh")
    assert after == fresh
    assert after != before


def test_chunk_keys_hold_the_settings_the_strategy_reads(station):
    sd = station.to_dict()
    longer = with_overrides(QUICK, ["mpc.horizon_steps=40"])
    assert assess.chunk_key("mpc", sd, longer) != assess.chunk_key("mpc", sd, QUICK)
    assert assess.chunk_key("sdpo", sd, longer) == assess.chunk_key("sdpo", sd, QUICK)
    finer = with_overrides(QUICK, ["sdp.n_soc=31"])
    assert assess.chunk_key("sdpa", sd, finer) != assess.chunk_key("sdpa", sd, QUICK)
    assert assess.chunk_key("greedy", sd, finer) == assess.chunk_key("greedy", sd, QUICK)
    # but a strategy that reads no setting still depends on the station
    other = station.replace(battery__capacity_kwh=2 * station.battery.capacity_kwh)
    assert assess.chunk_key("greedy", other.to_dict(), QUICK) != assess.chunk_key("greedy", sd, QUICK)


def test_a_strategy_sees_only_the_settings_in_its_key():
    view = assess.profile_for("sdpo", PAPER)
    assert view.sdp == PAPER.sdp and view.scenarios == PAPER.scenarios
    assert view.mpc is None and view.assess is None


@pytest.mark.slow
def test_workers_run_the_overridden_settings_not_the_named_profile(station, braking, tmp_path):
    """An MPC time limit changed through the API must reach the worker processes."""
    strict = with_overrides(QUICK, ["mpc.solver=pulp-highs", "mpc.time_limit_s=1e-6"])
    res = assess.assess(station, strict, braking[:1], ["reference", "mpc"], executor="process", n_workers=1,
                        cache_root=tmp_path, progress=False)
    m = res.metrics["mpc"]
    assert m["failures"][0] > 0 and m["fallback_decisions"][0] >= m["failures"][0]
    row = report.results_rows(res)[1]
    assert row["failed_solves"] == m["failures"].sum()
    assert report.fault_warnings([row]) and "failed solves" in report.fault_warnings([row])[0]
    assert f"{row['failed_solves']:,} / {row['fallback_decisions']:,}" in report.table_markdown(
        [row], {"profile": "quick", "n_assessment": 1, "seed": 0, "pm10_price": 0.0})


# -- chunks: checked on read ------------------------------------------------------------------


def _chunk_files(root: Path) -> list[Path]:
    return sorted(root.rglob("greedy_*.npz"))


def test_a_swapped_chunk_is_recomputed_not_used(station, braking, tmp_path, capfd):
    good = _greedy(station, braking, tmp_path / "good")
    root = tmp_path / "swapped"
    _greedy(station, braking, root)
    a, b = _chunk_files(root)[:2]
    shutil.copy(a, b)  # a valid chunk under another chunk's name
    again = _greedy(station, braking, root)
    np.testing.assert_array_equal(again.metrics["greedy"]["cost_eur"], good.metrics["greedy"]["cost_eur"])
    assert f"recomputing {b.name}" in capfd.readouterr().err


def test_a_short_or_foreign_chunk_is_recomputed(station, braking, tmp_path):
    good = _greedy(station, braking, tmp_path / "good")
    root = tmp_path / "short"
    _greedy(station, braking, root)
    f = _chunk_files(root)[0]
    with np.load(f) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(str(arrays.pop("header")))
    short = {k: (v[:-1] if v.ndim else v) for k, v in arrays.items()}
    header["checksum"] = assess._arrays_checksum(short)  # a self-consistent but short chunk
    assess.write_chunk(f, header, short)
    again = _greedy(station, braking, root)
    np.testing.assert_array_equal(again.metrics["greedy"]["cost_eur"], good.metrics["greedy"]["cost_eur"])
    # flipped values under an intact header fail the checksum
    arrays["cost_eur"] = arrays["cost_eur"] + 1.0
    assess.write_chunk(f, header | {"checksum": json.loads(str(np.load(f)["header"]))["checksum"]}, arrays)
    spec = next(sp for sp in assess.plan_chunks(station, QUICK, braking, ["greedy"], chunk_size=4, cache_root=root)["greedy"]
                if sp.path == f)
    with pytest.raises(assess.ChunkError, match="checksum|hold"):
        assess.read_chunk(spec)


def test_loading_refuses_a_chunk_that_changed_after_planning(station, braking, tmp_path):
    _greedy(station, braking, tmp_path)
    specs = assess.plan_chunks(station, QUICK, braking, ["greedy"], chunk_size=4, cache_root=tmp_path)
    a, b = specs["greedy"][:2]
    shutil.copy(a.path, b.path)
    with pytest.raises(assess.ChunkError, match=b.path.name):
        assess.load_result("quick", ["greedy"], specs, braking)


#: bit flips per cached file, at fixed-seed random positions (the probe flipped 200 bits of a chunk: 14 raised zlib.error)
N_FLIPS = 200
#: per-scenario figures that are timings: a recomputed chunk measures them again
TIMINGS = ("decision_mean_s", "decision_max_s")


def _flipped(intact: bytes, bit: int) -> bytes:
    damaged = bytearray(intact)
    damaged[bit // 8] ^= 1 << (bit % 8)
    return bytes(damaged)


def _bits(data: bytes, seed: int = 20240601, n: int = N_FLIPS) -> np.ndarray:
    return np.random.default_rng(seed).choice(len(data) * 8, min(n, len(data) * 8), replace=False)


def test_a_flipped_bit_anywhere_in_a_chunk_is_recomputed_or_read_as_written(station, braking, tmp_path, capfd):
    """One bit flipped at each of N_FLIPS positions of a real chunk, then the assessment run again: it never
    raises, and its numbers are the chunk's own, read as written (a bit of zip metadata nobody reads) or
    recomputed (the chunk was refused, with a note)."""
    w = braking[:1]
    root = tmp_path / "flips"
    good = _greedy(station, w, root, chunk_size=1)
    (path,) = _chunk_files(root)
    intact = path.read_bytes()
    capfd.readouterr()
    recomputed = 0
    for bit in _bits(intact):
        path.write_bytes(_flipped(intact, bit))
        again = _greedy(station, w, root, chunk_size=1)
        redone = f"recomputing {path.name}" in capfd.readouterr().err
        for m in assess.METRICS:
            if not (redone and m in TIMINGS):
                np.testing.assert_array_equal(again.metrics["greedy"][m], good.metrics["greedy"][m], err_msg=f"bit {bit}: {m}")
        for a, b in zip(again.controls["greedy"], good.controls["greedy"]):
            np.testing.assert_array_equal(a, b, err_msg=f"bit {bit}")
        recomputed += redone
        path.write_bytes(intact)
    assert recomputed > N_FLIPS // 2  # most bits are the arrays' compressed bytes: a flip there is always seen


def test_a_flipped_bit_in_the_other_npz_caches_is_refused_or_harmless(station, tmp_path):
    """The value cache (its .npz and its sidecar), the scenario sets and the study runner's job files read
    their .npz through the same reader: a flipped bit is their own refusal (then recomputed), never a traceback."""
    from ems_core.scenarios import ScenarioFileError, ScenarioSet
    from ems_core.sdp import cache
    from ems_core.studies import runner

    values = np.random.default_rng(3).normal(size=(3, 1, 4, 5))
    npz, side = tmp_path / "sdpo_tiny.npz", tmp_path / "sdpo_tiny.json"
    cache.save(npz, side, key="k", values=values, timings={}, meta={})
    intact, intact_side = npz.read_bytes(), side.read_bytes()
    info = cache.read_sidecar(side)
    for bit in _bits(intact):
        npz.write_bytes(_flipped(intact, bit))
        try:
            np.testing.assert_array_equal(cache.load(npz, info)[0], values)
        except cache.CacheCorruptedError:
            pass
    npz.write_bytes(intact)
    for bit in _bits(intact_side):
        side.write_bytes(_flipped(intact_side, bit))
        got = cache.read_sidecar(side)  # None is a miss (recompute); a changed key or shape is a miss or refused
        if got is not None and got.get("key") == "k":
            try:
                np.testing.assert_array_equal(cache.load(npz, got)[0], values)
            except cache.CacheCorruptedError:
                pass

    sset = ScenarioSet.from_array(np.random.default_rng(4).gamma(2.0, 1.0, (3, station.n_steps + 1)))
    f = sset.save(tmp_path / "optimization.npz")
    intact = f.read_bytes()
    for bit in _bits(intact):
        f.write_bytes(_flipped(intact, bit))
        try:
            assert ScenarioSet.load(f).braking_kwh.tobytes() == sset.braking_kwh.tobytes()
        except ScenarioFileError:
            pass

    job = tmp_path / "greedy_job.npz"
    np.savez_compressed(job, header=np.array(json.dumps({"key": "k", "format": runner.JOB_FORMAT})), cost_eur=values.ravel())
    intact = job.read_bytes()
    for bit in _bits(intact):
        job.write_bytes(_flipped(intact, bit))
        got = runner._read(job, "k")  # None: recomputed
        assert got is None or np.array_equal(got["cost_eur"], values.ravel())


def test_a_damaged_scenario_set_or_value_sidecar_is_recomputed_with_a_note(station, tmp_path, monkeypatch, capfd):
    """Both were recomputed, but silently (the sets: a log record at INFO; the sidecar: a miss): the note names the file."""
    import dataclasses

    from ems_core import laws
    from ems_core.profiles import ScenarioSizes, SdpGrid
    from ems_core.sdp import make_grids, solve_cached

    monkeypatch.setattr(paths, "cache_dir", lambda profile, kind="": tmp_path / kind)
    profile = dataclasses.replace(QUICK, scenarios=ScenarioSizes(n_optimization=12, n_assessment=3, n_atoms=2, seed=5))
    opt, ass = scenarios.load_or_make_sets(station, profile)
    (f,) = (tmp_path / "scenarios").glob("assessment_*.npz")
    f.write_bytes(f.read_bytes()[:300])
    capfd.readouterr()
    again = scenarios.load_or_make_sets(station, profile)
    assert again[1].braking_kwh.tobytes() == ass.braking_kwh.tobytes()
    assert f"recomputing the scenario sets: {f}" in capfd.readouterr().err

    grids = make_grids(station, SdpGrid(n_soc=4, n_pm10=4, n_w=2, n_ub=3, n_ub_online=5)).without_w()
    law = laws.kmeans_law(opt, 2)
    first = solve_cached(station, grids, law, "sdpo", cache_dir=tmp_path / "sdp")
    (side,) = (tmp_path / "sdp").glob("*.json")
    side.write_bytes(b"\xa2" + side.read_bytes()[1:])  # a flipped bit: not UTF-8
    capfd.readouterr()
    redone = solve_cached(station, grids, law, "sdpo", cache_dir=tmp_path / "sdp")
    assert not redone.from_cache and np.array_equal(redone.values, first.values)
    assert f"their sidecar {side} is unreadable" in capfd.readouterr().err
    assert solve_cached(station, grids, law, "sdpo", cache_dir=tmp_path / "sdp").from_cache


@pytest.fixture
def pids():
    """(the PID of a process that has exited, the PID of a live one): the writers of the temporaries below."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    yield dead.pid, live.pid
    live.kill()
    live.wait()


def _leave_temporaries(folder: Path, stem: str, pids) -> tuple[list[Path], list[Path]]:
    """Temporaries as killed and running writers leave them: (those to remove, those to keep)."""
    dead, live = pids
    host = outputs.HOST
    stale = [folder / f"{stem}.tmp-{host}-{dead}.npz", folder / f"{stem}.{dead}.tmp.npz",  # this version's, an earlier one's
             folder / f"{stem}.npz.tmp{dead}", folder / f"{stem}.tmp-elsewhere-{live}.npz"]  # the last one: a day old
    kept = [folder / f"{stem}.tmp-{host}-{live}.npz", folder / f"{stem}.{live}.tmp.json",  # a live writer's
            outputs.temporary_path(folder / f"{stem}.npz"),  # this process's
            folder / f"{stem}.tmp-elsewhere-{dead}.npz",  # another host's, young: its writer cannot be seen from here
            folder / "notes.tmp.txt", folder / f"{stem}.npz.tmp"]  # not temporaries of ours
    for f in stale + kept:
        f.write_bytes(b"half a file")
    day_old = time.time() - outputs.STALE_AFTER_S - 60
    os.utime(stale[-1], (day_old, day_old))
    return stale, kept


def test_the_temporaries_of_dead_writers_go_when_the_chunk_folder_is_next_written(station, braking, tmp_path, pids):
    """An interrupted write leaves NAME.tmp-HOST-PID.npz (earlier versions: NAME.PID.tmp.npz); the next chunk
    written into the folder removes those of dead processes, and never one a live process may still be writing."""
    _greedy(station, braking, tmp_path)
    chunks = _chunk_files(tmp_path)
    folder = chunks[0].parent
    stale, kept = _leave_temporaries(folder, chunks[0].stem, pids)
    _greedy(station, braking, tmp_path)  # nothing to write: nothing is cleaned
    assert all(f.exists() for f in stale + kept)
    chunks[-1].unlink()
    _greedy(station, braking, tmp_path)  # one chunk to write again
    assert [f.name for f in stale if f.exists()] == []
    assert [f.name for f in kept if not f.exists()] == []
    assert set(_chunk_files(tmp_path)) - set(kept) == set(chunks)  # and the chunk is back


def test_every_cache_writer_removes_the_temporaries_of_dead_writers(station, tmp_path, pids):
    from ems_core.scenarios import ScenarioSet
    from ems_core.sdp import cache

    writers = {
        "values": lambda d: cache.save(d / "sdpo_x.npz", d / "sdpo_x.json", key="k", values=np.zeros(3), timings={}, meta={}),
        "scenarios": lambda d: ScenarioSet.from_array(np.ones((2, station.n_steps + 1))).save(d / "optimization_k.npz"),
        "lambda": lambda d: tuning._write_choice(d / "lambda_k.json", tuning.LambdaChoice(0.0, 108.0, 109.0, "sdpo", 3, [])),
    }
    for name, write in writers.items():
        folder = tmp_path / name
        folder.mkdir()
        stale, kept = _leave_temporaries(folder, "any", pids)
        write(folder)
        assert [f.name for f in stale if f.exists()] == [], name
        assert [f.name for f in kept if not f.exists()] == [], name
    # a write that fails leaves no temporary of its own
    with pytest.raises(OSError):
        with outputs.atomic_file(tmp_path / "values" / "y.npz", "wb") as f:
            f.write(b"half")
            _raise(OSError("disk full"))
    assert not outputs.temporary_path(tmp_path / "values" / "y.npz").exists()
    assert not (tmp_path / "values" / "y.npz").exists()


def _raise(e: BaseException):
    raise e


@pytest.mark.slow
def test_chunks_do_not_depend_on_the_worker_count(station, braking, tmp_path):
    two = assess.assess(station, QUICK, braking, ["greedy"], executor="process", n_workers=2, chunk_size=4,
                        cache_root=tmp_path, progress=False)
    # max_chunks=0: computing anything at all would raise InterruptedError
    one = assess.assess(station, QUICK, braking, ["greedy"], executor="serial", n_workers=1, chunk_size=4,
                        cache_root=tmp_path, progress=False, max_chunks=0)
    np.testing.assert_array_equal(one.metrics["greedy"]["cost_eur"], two.metrics["greedy"]["cost_eur"])


# -- the λ choice ----------------------------------------------------------------------------


def test_a_corrupt_lambda_file_is_recomputed_naming_it(tmp_path, monkeypatch, capfd):
    path = tmp_path / "lambda.json"
    path.write_text('{"pm10_price": 0.001, "reference_mean')  # cut mid-write
    assert tuning._read_choice(path) is None
    assert str(path) in capfd.readouterr().err
    ok = tuning.LambdaChoice(1e-3, 108.0, 109.0, "sdpo", 3, [])
    tuning._write_choice(path, ok)
    assert tuning._read_choice(path) == ok
    # a write that fails half-way leaves the old file whole
    monkeypatch.setattr(os, "replace", lambda *a: (_ for _ in ()).throw(OSError("disk full")))
    with pytest.raises(OSError):
        tuning._write_choice(path, tuning.LambdaChoice(2e-3, 108.0, 109.0, "sdpo", 3, []))
    assert tuning._read_choice(path) == ok


@pytest.mark.parametrize("value", ["0.003", '"abc"', "NaN", "true", "null", "-0.002"])
def test_an_edited_lambda_file_is_recomputed_not_used(station, tmp_path, monkeypatch, capfd, value):
    """The probe edited the cached λ: 0.003 (valid JSON, off the grid) was used and reported; "abc" or NaN
    ended in a ValueError or StationError traceback. Every edit is now recomputed, with a note naming the file."""
    chosen = tuning.LambdaChoice(2e-3, 108.0, 109.0, "sdpo", 20, [{"pm10_price": 2e-3}])
    sweeps = []

    def sweep(*args, **kw):  # the λ rule, without its SDPO solves
        sweeps.append(1)
        return chosen

    monkeypatch.setattr(tuning, "choose_pm10_price", sweep)
    monkeypatch.setattr(scenarios, "load_or_make_sets", lambda st, p: (types.SimpleNamespace(braking_kwh=None), None))
    monkeypatch.setattr(paths, "cache_dir", lambda profile, kind="": tmp_path)
    assert tuning.tuned_station(QUICK, station)[1] == chosen
    assert tuning.tuned_station(QUICK, station)[1] == chosen and len(sweeps) == 1  # read from the cache
    (path,) = tmp_path.glob("lambda_*.json")
    text = path.read_text()
    edited = re.sub(r'"pm10_price": [^,\n]+', f'"pm10_price": {value}', text, count=1)  # the choice's, not a sweep row's
    assert edited != text
    path.write_text(edited)
    capfd.readouterr()
    tuned, choice = tuning.tuned_station(QUICK, station)
    assert choice == chosen and tuned.objective.pm10_price_eur_m3_per_ug == 2e-3 and len(sweeps) == 2
    assert f"the cached λ choice {path}" in capfd.readouterr().err
    assert tuning._read_choice(path) == chosen  # and the file is whole again


def test_a_lambda_file_is_used_only_with_its_checksum_and_a_value_of_its_grid(tmp_path):
    path = tmp_path / "lambda.json"
    tuning._write_choice(path, tuning.LambdaChoice(5e-4, 108.0, 109.0, "sdpo", 3, []))
    record = json.loads(path.read_text())
    assert record["lambda_grid"] == list(tuning.LAMBDA_GRID) and len(record["checksum"]) == 64
    for edit in (lambda r: r["choice"].update(pm10_price=3e-3),  # checksum made to match: still off the grid
                 lambda r: r.update(lambda_grid=[*r["lambda_grid"], 3e-3]) or r["choice"].update(pm10_price=3e-3)):
        forged = json.loads(json.dumps(record))
        edit(forged)
        forged["checksum"] = tuning._checksum(forged)
        path.write_text(json.dumps(forged))
        assert tuning._read_choice(path) is None


def test_the_lambda_key_holds_the_code(station, monkeypatch):
    before = tuning.choice_key(station, QUICK)
    monkeypatch.setattr(tuning.fingerprint, "code_digest", lambda *names: "another version")
    assert tuning.choice_key(station, QUICK) != before


#: modules the λ sweep runs (the SDP solver, kernels, online policy and value cache, the laws, the
#: model, the decision loop, the runner, the rule), and modules it cannot run (a figure, the command line)
SWEPT = ("sdp/policy.py", "sdp/_kernels.py", "sdp/solve.py", "sdp/build.py", "sdp/cache.py", "laws/ar1.py",
         "laws/offline.py", "dynamics.py", "policies.py", "assess.py", "calibration.py", "tuning.py")
NOT_SWEPT = ("plots/sdp.py", "cli.py", "report.py")


def test_the_lambda_key_holds_the_code_of_everything_the_sweep_runs(station, tmp_path, monkeypatch):
    """The probe: SDPO's online policy edited to force one mode, and the λ cached by the code before
    the edit came back. An edit of any module the sweep runs must change the key; one of a module it
    cannot run leaves the cached λ valid."""
    tree = tmp_path / "tree"
    shutil.copytree(paths.PACKAGE_DIR, tree / "ems_core", ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(paths, "PROJECT_DIR", tree)  # the code the keys read
    fingerprint.module_closure.cache_clear()
    try:
        for module in SWEPT + NOT_SWEPT:
            before = tuning.choice_key(station, QUICK)
            with (tree / "ems_core" / module).open("a") as f:
                f.write("\nEDITED = True\n")
            fingerprint.module_closure.cache_clear()
            assert (tuning.choice_key(station, QUICK) != before) == (module in SWEPT), module
    finally:
        fingerprint.module_closure.cache_clear()


# -- reports: one set, or none; partial runs elsewhere ------------------------------------------


def test_a_report_is_written_whole_or_not_at_all(station, braking, tmp_path, monkeypatch):
    res = assess.assess(station, QUICK, braking, ["reference", "greedy"], executor="serial", chunk_size=4,
                        cache_root=tmp_path / "cache", progress=False)
    out, exp = tmp_path / "figures", tmp_path / "exports"
    meta = {"profile": "quick", "n_assessment": len(braking), "seed": 7, "pm10_price": 1e-3}
    with outputs.staged(out, exp) as (o, e):
        report.write_all(station, res, o, meta, export_dir=e)
    before = {p: p.read_bytes() for p in [*out.iterdir(), *exp.iterdir()]}
    assert {"results.json", "results.md", "per_scenario_metrics.csv.gz"} <= {p.name for p in before}

    def disk_full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(report.np, "savez_compressed", disk_full)  # the controls export, written last
    with pytest.raises(OSError, match="No space"):
        with outputs.staged(out, exp) as (o, e):
            report.write_all(station, res, o, {**meta, "pm10_price": 2e-3}, export_dir=e)
    after = {p: p.read_bytes() for p in [*out.iterdir(), *exp.iterdir()]}
    assert after == before  # not one file changed, no staging folder left behind


def test_only_the_canonical_run_writes_the_profiles_figures(station):
    every = list(assess.STRATEGIES)
    assert experiment.output_dirs(PAPER, None, every)[0] == paths.figures_dir("paper")
    for profile, st, strategies in [
        (PAPER, None, ["reference", "greedy"]),
        (with_overrides(PAPER, ["mpc.time_limit_s=30"]), None, every),
        (PAPER, station.replace(battery__capacity_kwh=160.0), every),
    ]:
        figures, exports = experiment.output_dirs(profile, st, strategies)
        assert figures != paths.figures_dir("paper")
        assert figures.is_relative_to(paths.BUILD_DIR / "paper" / "runs")


# -- interrupts and kills ------------------------------------------------------------------------

_LONG_RUN = textwrap.dedent(
    """
    import signal
    import sys
    # as in a terminal: a job started in the background of a non-interactive shell (CI)
    # inherits SIGINT ignored, and Python then keeps it ignored
    signal.signal(signal.SIGINT, signal.default_int_handler)
    import numpy as np
    from ems_core import assess
    from ems_core.cli import interrupted
    from ems_core.profiles import QUICK
    from ems_core.station import default_station
    st = default_station()
    w = np.random.default_rng(1).gamma(2.0, 1.5, (3000, st.n_steps + 1)) * (st.inputs.trains_per_h > 0)
    try:
        assess.assess(st, QUICK, w, ["greedy"], executor="process", n_workers=2, chunk_size=10,
                      cache_root=sys.argv[1], progress=False)
    except assess.AssessmentInterrupted as e:  # as `python -m ems_core assess` does
        sys.exit(interrupted(str(e)))
    """
)


def _start_long_run(tmp_path: Path) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", _LONG_RUN, str(tmp_path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + START_WITHIN_S
    while not list(tmp_path.rglob("greedy_*.npz")):
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"the run did not start: {proc.communicate()[1][-2000:]}")  # communicate closes the pipes
        time.sleep(0.2)
    return proc


def _descendants(pid: int) -> list:
    import psutil

    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


@pytest.mark.slow
@pytest.mark.parametrize("presses", [1, 2])
def test_ctrl_c_stops_the_run_within_seconds_and_says_how_to_resume(tmp_path, presses):
    proc = _start_long_run(tmp_path)
    children = _descendants(proc.pid)
    for _ in range(presses):
        os.killpg(proc.pid, signal.SIGINT)  # the terminal sends it to the whole group
        time.sleep(0.3)
    try:
        _, err = proc.communicate(timeout=STOP_WITHIN_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail(f"the run hung after {presses} Ctrl-C")
    assert proc.returncode == 130, err[-2000:]
    assert "rerun the same command to resume" in err
    assert len(list(tmp_path.rglob("greedy_*.npz"))) < 300  # the queue was cancelled, not drained
    import psutil

    assert not [c for c in children if c.is_running() and c.status() != psutil.STATUS_ZOMBIE]


@pytest.mark.slow
def test_workers_exit_when_their_parent_is_killed(tmp_path):
    import psutil

    proc = _start_long_run(tmp_path)
    children = _descendants(proc.pid)
    assert children
    proc.kill()
    proc.communicate()
    gone, alive = psutil.wait_procs(children, timeout=STOP_WITHIN_S)
    for c in alive:
        c.kill()
    assert not alive, f"{len(alive)} worker(s) outlived their parent"


# -- the command line checks before it works --------------------------------------------------------


@pytest.mark.parametrize(
    "argv, says",
    [
        (["assess", "--strategies", "nope"], "unknown strategies"),
        (["assess", "--workers", "0"], "≥ 1"),
        (["assess", "--workers", "-3"], "≥ 1"),
        (["assess", "--set", "mpc.nope=1"], "no setting 'nope'"),
        (["assess", "--set", "mpc.horizon_steps=long"], "expects a int"),
        (["reproduce", "--only", "99"], "no notebook starts with 99"),
        pytest.param(["assess", "--scheduler", "tcp://127.0.0.1:9"], "no dask scheduler answers", marks=pytest.mark.slow),
    ],
)
def test_bad_arguments_fail_before_any_work_with_one_line(argv, says, tmp_path):
    env = {**os.environ, "EMS_SUBWAY_BUILD_DIR": str(tmp_path)}
    out = subprocess.run([sys.executable, "-m", "ems_core", *argv], capture_output=True, text=True, env=env)
    assert out.returncode != 0
    assert says in out.stderr
    assert sum("error" in line for line in out.stderr.splitlines()) == 1
    assert not [p for p in tmp_path.rglob("*") if p.is_file()]  # no scenario set, no λ sweep, nothing


def test_the_lambda_sweep_runs_on_the_executor_it_is_given(station, monkeypatch):
    seen = []
    real = assess.assess

    def spy(*args, **kw):
        seen.append((kw.get("executor"), kw.get("scheduler"), kw.get("n_workers")))
        return real(*args, **{**kw, "executor": "serial", "scheduler": None})

    monkeypatch.setattr(tuning.assess, "assess", spy)
    w = np.zeros((2, station.n_steps + 1))
    tuning.choose_pm10_price(station, QUICK, w, strategy="greedy", executor="dask", n_workers=3,
                             scheduler="tcp://example:8786")
    assert seen and all(s == ("dask", "tcp://example:8786", 3) for s in seen)
