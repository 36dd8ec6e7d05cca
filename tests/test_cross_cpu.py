"""The same small case on two builds of the numerical stack gives the same decisions (``make test``).

``benchmarks/cross_cpu.py`` runs every strategy twice, in fresh processes sharing no cache:
as this machine is, and with NumPy's dispatch above the x86-64 baseline off, Numba's generic
target and OpenBLAS's pre-AVX kernels. On any machine the second build takes other code
paths than the first (AVX-512 or not), so their rounding differs; the decisions must not.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from ems_core.ulps import CROSS_MACHINE_ULPS

SCRIPT = Path(__file__).resolve().parent.parent / "benchmarks" / "cross_cpu.py"
#: a day each of every strategy (the quick profile's laws and grids are fitted in each build)
N_SCENARIOS = 2


@pytest.fixture(scope="module")
def summary(tmp_path_factory):
    out = tmp_path_factory.mktemp("cross_cpu")
    subprocess.run([sys.executable, str(SCRIPT), "--profile", "quick", "--n-scenarios", str(N_SCENARIOS), "--out", str(out)],
                   check=True, capture_output=True, text=True)
    return json.loads((out / "cross_cpu.json").read_text())


@pytest.mark.slow
def test_the_second_build_takes_other_code_paths(summary):
    host, base = summary["builds"]["host"], summary["builds"]["baseline"]
    assert base["numba_cpu_name"] == "generic" and host["numba_cpu_name"] != "generic"
    assert base["openblas_architecture"] != host["openblas_architecture"]  # OpenBLAS names Prescott's kernels its own way
    assert not any(k in base["numpy_dispatch"] for k in ("X86_V3", "X86_V4"))
    assert host != base


@pytest.mark.slow
def test_two_builds_give_the_same_decisions_and_floats_to_ulps(summary):
    rows = {r["what"]: r for r in summary["rows"]}
    assert set(rows) >= {"reference", "greedy", "mpc", "sdpo", "sdpa", "sdpl", "perfect_foresight"}
    for name, r in rows.items():
        if name.startswith("braking energy"):
            assert r["max_ulps"] <= CROSS_MACHINE_ULPS, name
            continue
        assert r["decisions_differing"] == 0 and r["modes_differing"] == 0, name
        assert r["max_power_ulps"] <= CROSS_MACHINE_ULPS, name
        assert r["max_cost_eur_ulps"] <= CROSS_MACHINE_ULPS and r["max_objective_ulps"] <= CROSS_MACHINE_ULPS, name
        assert r["same_printed_digits"], name
