"""The law cache: a law read back is bit for bit the law fitted; keys follow the inputs; damage is refitted;
processes that miss together fit once; a hit is read in silence."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from ems_core import laws, paths, progress
from ems_core.profiles import QUICK, ScenarioSizes
from ems_core.scenarios import ScenarioSet, make_sets
from ems_core import law_cache
from ems_core.sdp import build
from ems_core.station import default_station

K = 3


@pytest.fixture(scope="module")
def sets():
    """Two small generated optimization sets (another seed), of the shipped station's T."""
    a, _ = make_sets(default_station(), ScenarioSizes(n_optimization=40, n_assessment=12, n_atoms=K, seed=9))
    b, _ = make_sets(default_station(), ScenarioSizes(n_optimization=40, n_assessment=12, n_atoms=K, seed=10))
    return a, b


@pytest.fixture
def notes(monkeypatch):
    """The progress notes said during a test."""
    said: list[str] = []
    monkeypatch.setattr(progress, "note", said.append)
    return said


def _assert_same_bits(x, y):
    """Every field of two laws: arrays of the same dtype, shape and bytes; scalars of the same type and value."""
    assert type(x) is type(y)
    for f in dataclasses.fields(x):
        if f.name == "_cache":
            continue
        u, v = getattr(x, f.name), getattr(y, f.name)
        if isinstance(u, np.ndarray):
            assert u.dtype == v.dtype and u.shape == v.shape and u.tobytes() == v.tobytes(), f.name
            assert not v.flags.writeable, f"{f.name} is writeable"
        else:
            assert type(u) is type(v) and (u == v or (u != u and v != v)), f.name


def test_a_law_read_back_is_the_law_fitted_bit_for_bit(sets, tmp_path, notes):
    opt = sets[0]
    fresh_of, fresh_on = laws.kmeans_law(opt, K), laws.fit_for_optimizers(opt)
    law_cache.kmeans_law(opt, K, tmp_path)  # a miss: fitted and stored
    law_cache.log_ar1(opt, tmp_path)
    assert len(notes) == 2 and all(n.startswith("fitting the") for n in notes)
    of, on = law_cache.kmeans_law(opt, K, tmp_path), law_cache.log_ar1(opt, tmp_path)  # hits: read
    assert len(notes) == 2, "a hit says nothing"
    _assert_same_bits(fresh_of, of)
    _assert_same_bits(fresh_on, on)
    assert on.source == fresh_on.source
    # what the optimizers read of the law is the same too, not only its stored fields
    for t in (1, 100, opt.n_steps):
        for w in (0.0, 0.7):
            c, d = on.conditional(t, w), fresh_on.conditional(t, w)
            assert c.atoms_kwh.tobytes() == d.atoms_kwh.tobytes() and c.probs.tobytes() == d.probs.tobytes()


def test_the_key_follows_the_set_k_and_the_code_but_not_lambda(sets, monkeypatch):
    a, b = sets
    key = law_cache.law_key("kmeans", a, K)
    assert law_cache.law_key("kmeans", a, K + 1) != key
    assert law_cache.law_key("kmeans", b, K) != key
    assert law_cache.law_key("ar1", a) != law_cache.law_key("ar1", b)
    changed = np.array(a.braking_kwh)
    changed[0, 5] += 1e-9
    assert law_cache.law_key("kmeans", dataclasses.replace(a, braking_kwh=changed), K) != key
    assert law_cache.law_key("kmeans", ScenarioSet.from_array(a.braking_kwh), K) != key  # another seal
    # the set of a station that differs only in λ is the same set: the same key
    other_lambda = default_station().replace(objective__pm10_price_eur_m3_per_ug=3e-4)
    same, _ = make_sets(other_lambda, ScenarioSizes(n_optimization=40, n_assessment=12, n_atoms=K, seed=9))
    assert law_cache.law_key("kmeans", same, K) == key
    monkeypatch.setattr(law_cache, "code_version", lambda: "another fitting code")
    assert law_cache.law_key("kmeans", a, K) != key


def _files(folder, kind):
    return next(folder.glob(f"{kind}_*.npz")), next(folder.glob(f"{kind}_*.json"))


def _flip_a_byte(path):
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10
    path.write_bytes(bytes(data))


def _edit_a(path):
    info = json.loads(path.read_text())
    info["scalars"]["a"] = 0.5
    path.write_text(json.dumps(info))


@pytest.mark.parametrize("damage", [
    lambda npz, side: _flip_a_byte(npz),
    lambda npz, side: npz.write_bytes(npz.read_bytes()[:-40]),
    lambda npz, side: npz.unlink(),
    lambda npz, side: side.write_text("{not json"),
    lambda npz, side: _edit_a(side),
], ids=["flipped-bit", "truncated", "npz-missing", "sidecar-unreadable", "sidecar-edited"])
def test_a_damaged_file_is_refitted_never_trusted(sets, tmp_path, notes, damage):
    opt = sets[0]
    fresh = laws.fit_for_optimizers(opt)
    law_cache.log_ar1(opt, tmp_path)
    damage(*_files(tmp_path, "ar1"))
    notes.clear()
    again = law_cache.log_ar1(opt, tmp_path)
    _assert_same_bits(fresh, again)
    assert any("fitting the" in n for n in notes), notes
    notes.clear()
    _assert_same_bits(fresh, law_cache.log_ar1(opt, tmp_path))  # overwritten: a hit now, in silence
    assert notes == []


_WORKER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from ems_core import laws
    from ems_core.profiles import ScenarioSizes
    from ems_core.scenarios import make_sets
    from ems_core import law_cache
    from ems_core.station import default_station

    folder, go = Path(sys.argv[1]), Path(sys.argv[2])
    opt, _ = make_sets(default_station(), ScenarioSizes(n_optimization=40, n_assessment=12, n_atoms=3, seed=9))
    real = laws.kmeans_law
    def slow(s, k):  # a fit long enough for the other process to miss too, were there no lock
        time.sleep(2.0)
        return real(s, k)
    laws.kmeans_law = slow
    print("ready", flush=True)
    while not go.exists():
        time.sleep(0.01)
    law = law_cache.kmeans_law(opt, 3, folder)
    print(law.atoms_kwh.tobytes().hex()[:64], flush=True)
""")


def test_processes_that_miss_together_fit_once(sets, tmp_path):
    """Two processes asking for one law at once: one fits (one note on stderr), the other waits and reads it."""
    go = tmp_path / "go"
    env = dict(os.environ, EMS_SUBWAY_BUILD_DIR=str(paths.BUILD_DIR))
    procs = [subprocess.Popen([sys.executable, "-c", _WORKER, str(tmp_path / "laws"), str(go)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    for p in procs:
        assert p.stdout.readline().strip() == "ready"
    go.touch()
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), [e for _, e in outs]
    fits = sum(e.count("fitting the braking laws") for _, e in outs)
    assert fits == 1, [e for _, e in outs]
    assert outs[0][0] == outs[1][0]
    assert outs[0][0].strip() == laws.kmeans_law(sets[0], K).atoms_kwh.tobytes().hex()[:64]


def test_fit_laws_reads_the_cache_once_per_process(sets, monkeypatch, notes):
    """A λ sweep builds SDPO once per λ on one set: fitted once, read once, the same objects after."""
    opt, other = sets
    monkeypatch.setattr(build, "_LAWS", {})
    calls = []
    real = law_cache.kmeans_law
    monkeypatch.setattr(law_cache, "kmeans_law", lambda s, k, d: calls.append(s.sha256) or real(s, k, d))
    first = build.fit_laws(opt, QUICK)
    assert build.fit_laws(opt, QUICK) is not None and build.fit_laws(opt, QUICK)[0] is first[0]
    assert build.fit_ar1(opt, QUICK) is first[1] and len(calls) == 1
    build.fit_laws(other, QUICK)
    assert calls == [opt.sha256, other.sha256]
    assert law_cache.law_key("kmeans", opt, QUICK.scenarios.n_atoms) in " ".join(
        p.name for p in law_cache.folder(QUICK).iterdir())


def test_the_mpc_forecaster_is_the_cached_log_ar1(notes):
    """The MPC's default forecaster is make_forecaster's log-AR(1) bit for bit, read from the cache after its first fit."""
    from ems_core.mpc import default_forecaster, make_forecaster
    from ems_core.scenarios import load_or_make_sets

    st = default_station()
    opt, _ = load_or_make_sets(st, QUICK)
    _assert_same_bits(make_forecaster(opt, prefer="ar1"), default_forecaster(st, QUICK))
    notes.clear()
    default_forecaster(st, QUICK)
    assert not any("fitting" in n for n in notes), notes
