"""The decision service, driven as a client drives it: a subprocess, JSON lines in and out."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from ems_core import laws, paths
from ems_core.beyond import policy_file
from ems_core.profiles import ScenarioSizes, SdpGrid
from ems_core.scenarios import make_sets
from ems_core.sdp import SdpaPolicy, make_grids, solve_cached
from ems_core.station import default_station, load_station

#: tiny grids and sets: the point is the protocol, not the policy's quality
TINY = SdpGrid(n_soc=6, n_pm10=6, n_w=4, n_ub=5, n_ub_online=9)
SIZES = ScenarioSizes(n_optimization=60, n_assessment=3, n_atoms=4, seed=9)
#: a request well inside the tiny policy's grids, and where the battery can both charge and discharge
GOOD = {"t": 300, "soc_kwh": 50.0, "pm10_ugm3": 120.0, "w_kwh": 2.5}


@pytest.fixture(scope="module")
def policy_path(tmp_path_factory):
    """A quick SDPA policy file of the shipped station."""
    station = default_station()
    opt, _ = make_sets(station, SIZES)
    law = laws.fit_for_optimizers(opt)
    grids = make_grids(station, TINY, braking_samples_kwh=opt.braking_kwh)
    pol = SdpaPolicy(solve_cached(station, grids, law, "sdpa", cache_dir=None), station, law)
    return policy_file.export_policy(pol, tmp_path_factory.mktemp("serve") / "sdpa.npz", station=station)


def _serve(path, text: str, *extra: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, EMS_SUBWAY_BUILD_DIR=str(paths.BUILD_DIR))
    return subprocess.run([sys.executable, "-m", "ems_core", "serve", "--policy", str(path), *extra], input=text,
                          capture_output=True, text=True, timeout=300, env=env, cwd=paths.PROJECT_DIR)


def _lines(*requests) -> str:
    return "".join((r if isinstance(r, str) else json.dumps(r)) + "\n" for r in requests)


def test_each_request_line_gets_the_decision_of_the_file(policy_path):
    """One reply a request, in order, each the loaded policy's own decision; ids are echoed."""
    reqs = [dict(GOOD, id=1), {"t": 0, "soc_kwh": 24.0, "pm10_ugm3": 71.7, "w_kwh": 0.0},
            {"t": 719, "soc_kwh": 72.0, "pm10_ugm3": 90.0, "w_kwh": 1.0, "id": "last"}]
    run = _serve(policy_path, _lines(*reqs))
    assert run.returncode == 0, run.stderr
    replies = [json.loads(x) for x in run.stdout.splitlines()]
    assert len(replies) == len(reqs)
    loaded = policy_file.load_policy(policy_path)
    for req, rep in zip(reqs, replies):
        want = loaded.decide(req["t"], req["soc_kwh"], req["pm10_ugm3"], req["w_kwh"]).as_dict()
        assert {k: v for k, v in rep.items() if k != "id"} == want
        assert rep.get("id") == req.get("id")
    assert "serving SDPA" in run.stderr


#: bad request lines and what their error must say
BAD = [
    ("{not json", "not JSON"),
    ("[1, 2]", "JSON object"),
    (json.dumps({"t": 300, "soc_kwh": 50.0, "pm10_ugm3": 120.0}), "missing fields ['w_kwh']"),
    (json.dumps(dict(GOOD, soc=1.0)), "unknown fields ['soc']"),
    (json.dumps(dict(GOOD, t="300")), "t must be a number"),
    (json.dumps(dict(GOOD, w_kwh=True)), "w_kwh must be a number"),
    (json.dumps(dict(GOOD, t=720)), "t must be a step in 0..719"),
    (json.dumps(dict(GOOD, t=1.5)), "t must be a step"),
    (json.dumps(dict(GOOD, soc_kwh=1e6)), "soc_kwh must lie in the SoC window"),
    (json.dumps(dict(GOOD, pm10_ugm3=-1.0)), "pm10_ugm3 must be finite and non-negative"),
    (json.dumps(dict(GOOD, t=720, id="x")), "t must be a step"),
]


def test_a_bad_line_gets_one_error_line_and_the_service_goes_on(policy_path):
    """Each bad line between two good ones: one error line (JSON, with the line's id if it had one), then the next answer."""
    lines = [dict(GOOD, id="first")]
    for k, (bad, _) in enumerate(BAD):
        lines += [bad, "", dict(GOOD, id=k)]  # the blank line is skipped
    run = _serve(policy_path, _lines(*lines))
    assert run.returncode == 0, run.stderr
    replies = [json.loads(x) for x in run.stdout.splitlines()]  # every line is JSON, the errors' too
    assert len(replies) == 1 + 2 * len(BAD)
    good = {k: v for k, v in replies[0].items() if k != "id"}
    assert "error" not in good
    for k, (bad, message) in enumerate(BAD):
        err, after = replies[1 + 2 * k], replies[2 + 2 * k]
        assert set(err) <= {"error", "id"} and message in err["error"], (bad, err)
        assert err.get("id") == ("x" if '"id": "x"' in bad else None)
        assert after == {"id": k, **good}  # the same request after the bad line: the same decision


def test_an_unusable_file_is_one_error_line_and_status_1(policy_path, tmp_path):
    run = _serve(tmp_path / "missing.npz", _lines(GOOD))
    assert run.returncode == 1 and run.stdout == ""
    assert run.stderr.strip().startswith("error: policy file not found") and len(run.stderr.strip().splitlines()) == 1
    other = paths.PROJECT_DIR / "examples" / "small_station.toml"
    run = _serve(policy_path, _lines(GOOD), "--station", str(other))
    assert run.returncode == 1 and "solved for another station" in run.stderr
    assert load_station(other).name  # the example station is a valid station: refused for being another
