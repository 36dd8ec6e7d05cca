"""Benchmark of policy files: their size, the export, the load, the decision and the decision service.

    .venv/bin/python benchmarks/bench_policy_file.py --profile quick|paper [--strategy sdpo sdpa] [--requests 500]

For each strategy, on the shipped station with the assessment's λ (read from the profile's
``pm10_price_choice.json`` when notebook 05 wrote one, else the cached λ choice):

* the export, ``python -m ems_core policy export`` in a fresh process, twice: the first
  solves the value functions if the value cache lacks them, the second reads them (the
  wall time a user waits, imports included);
* the file: its size, array by array (the value slabs, the law, the rest), beside what
  format 2 held for the values alone (float64, V_0..V_T), and how many steps are float32;
* in a fresh process: the imports, ``load_policy`` (its code check, the read and check of
  the arrays, the policy object), then a day of decisions in order (t = 0..T−1, each
  step's slab decoded on its first read) and the same day again;
* ``python -m ems_core serve``: ``--requests`` requests sent one at a time, each reply read
  before the next request is written (a day's steps in order, cycling), the round trip timed.

Prints the table and writes ``policy_file_benchmark.md`` / ``.csv`` and ``.json`` to
``paths.figures_dir(profile)`` (paper: ``figures/``, quick: ``build/quick/figures/``). Wall
times (``time.perf_counter``); the machine's load at the start and end is in the preamble.
Nothing measured here decides a result, and no test asserts a time.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ems_core import paths
from ems_core.outputs import markdown_table, write_json, write_table

COLUMNS = ["strategy", "file_MB", "values_MB", "law_MB", "format2_values_MB", "float32_steps", "float64_steps",
           "export_first_s", "export_s", "import_s", "load_s", "load_code_check_s", "load_read_s", "load_build_s",
           "first_day_ms_median", "first_day_ms_max",
           "decision_ms_median", "decision_ms_p99", "serve_ms_median", "serve_ms_p99"]
#: the state of the timed decisions (SoC as a share of the window, PM10 as a share of the grid, last braking kWh)
STATE = (0.5, 0.5, 1.0)

_LOAD_AND_DECIDE = """
import json, sys, time
from pathlib import Path
t0 = time.perf_counter()
import numpy as np
from ems_core.beyond import policy_file
t1 = time.perf_counter()
policy_file.code_version()  # the code check's digest, kept for the load below
t_code = time.perf_counter()
policy_file._read(Path(sys.argv[1]))
t_read = time.perf_counter()
pol = policy_file.load_policy(sys.argv[1])
t2 = time.perf_counter()
g, (fs, fc, w) = pol.policy.result.grids, json.loads(sys.argv[2])
s = g.soc_kwh[0] + fs * (g.soc_kwh[-1] - g.soc_kwh[0])
c = g.pm10_ugm3[0] + fc * (g.pm10_ugm3[-1] - g.pm10_ugm3[0])
days = []
for _ in range(2):
    ms = []
    for t in range(pol.n_steps):
        a = time.perf_counter()
        pol.decide(t, s, c, w)
        ms.append(1e3 * (time.perf_counter() - a))
    days.append(ms)
print(json.dumps({"import_s": t1 - t0, "code_check_s": t_code - t1, "read_s": t_read - t_code,
                  "load_s": (t2 - t_read) + (t_code - t1), "days_ms": days}))
"""


def _lambda(profile: str) -> str:
    """The assessment's λ, as ``policy export --pm10-price`` takes it."""
    choice = paths.figures_dir(profile) / "pm10_price_choice.json"
    if choice.is_file():
        return repr(float(json.loads(choice.read_text())["pm10_price"]))
    return "tuned"


def _export(strategy: str, profile: str, lam: str, out: Path) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "ems_core", "policy", "export", "--strategy", strategy, "--profile", profile,
                    "--pm10-price", lam, "--out", str(out), "--force"], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def _sizes(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        header = json.loads(str(z["header"]))
        nbytes = {k: z[k].nbytes for k in z.files}
    shape = header["values"]["shape"]
    return {"file_MB": path.stat().st_size / 1e6,
            "values_MB": sum(v for k, v in nbytes.items() if k.startswith("values_")) / 1e6,
            "law_MB": sum(v for k, v in nbytes.items() if k.startswith("law__")) / 1e6,
            "format2_values_MB": 8 * int(np.prod(shape)) / 1e6,
            "float32_steps": header["values"]["float32_steps"], "float64_steps": len(header["values"]["float64_steps"])}


def _load_and_decide(path: Path) -> dict:
    run = subprocess.run([sys.executable, "-c", _LOAD_AND_DECIDE, str(path), json.dumps(STATE)], check=True,
                         capture_output=True, text=True)
    r = json.loads(run.stdout)
    first, second = np.array(r["days_ms"][0]), np.array(r["days_ms"][1])
    return {"import_s": r["import_s"], "load_s": r["load_s"], "load_code_check_s": r["code_check_s"],
            "load_read_s": r["read_s"], "load_build_s": r["load_s"] - r["code_check_s"] - r["read_s"],
            "first_day_ms_median": float(np.median(first)),
            "first_day_ms_max": float(first.max()), "decision_ms_median": float(np.median(second)),
            "decision_ms_p99": float(np.percentile(second, 99))}


def _serve(path: Path, n_requests: int) -> dict:
    """Round trips through ``serve``, after its ready line."""
    from ems_core.beyond.policy_file import load_policy

    g = load_policy(path).policy.result.grids
    s = float(g.soc_kwh[0] + STATE[0] * (g.soc_kwh[-1] - g.soc_kwh[0]))
    c = float(g.pm10_ugm3[0] + STATE[1] * (g.pm10_ugm3[-1] - g.pm10_ugm3[0]))
    T = int(json.loads(str(np.load(path, allow_pickle=False)["header"]))["n_steps"])
    proc = subprocess.Popen([sys.executable, "-m", "ems_core", "serve", "--policy", str(path)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1)
    proc.stderr.readline()  # "serving ...": loaded
    ms = []
    for k in range(n_requests):
        line = json.dumps({"t": k % T, "soc_kwh": s, "pm10_ugm3": c, "w_kwh": STATE[2], "id": k}) + "\n"
        a = time.perf_counter()
        proc.stdin.write(line)
        proc.stdin.flush()
        reply = json.loads(proc.stdout.readline())
        ms.append(1e3 * (time.perf_counter() - a))
        if reply.get("id") != k or "error" in reply:
            raise RuntimeError(f"serve answered {reply} to {line}")
    proc.stdin.close()
    proc.wait(timeout=60)
    ms = np.array(ms[T:] if n_requests > 2 * T else ms)  # after a first day, when every step's slab is read
    return {"serve_ms_median": float(np.median(ms)), "serve_ms_p99": float(np.percentile(ms, 99))}


def run_benchmark(profile: str, strategies, n_requests: int) -> dict:
    lam = _lambda(profile)
    load0 = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for strategy in strategies:
            out = Path(tmp) / f"{strategy}.npz"
            row = {"strategy": strategy.upper(), "export_first_s": _export(strategy, profile, lam, out)}
            row["export_s"] = _export(strategy, profile, lam, out)
            row |= _sizes(out) | _load_and_decide(out) | _serve(out, n_requests)
            print(f"  {row['strategy']}: {row['file_MB']:.1f} MB, export {row['export_s']:.1f} s, load "
                  f"{row['load_s']:.2f} s, decision {row['decision_ms_median']:.3f} ms", flush=True)
            rows.append(row)
    return {"profile": profile, "pm10_price": lam, "n_requests": n_requests, "rows": rows, "cpu_count": os.cpu_count(),
            "load_average_start": list(load0), "load_average_end": list(os.getloadavg())}


def write_benchmark(bench: dict, out_dir) -> list:
    pre = (f"Policy-file benchmark, profile {bench['profile']}, shipped station, λ = {bench['pm10_price']}: sizes in "
           "MB (format2_values_MB: what the values took in format 2, float64 whole); export: `policy export` in a "
           "fresh process, first run then with the value functions cached; load: `load_policy` after the imports; "
           "load_code_check_s: its code-version digest, load_read_s: reading the arrays, load_build_s: their checksums "
           "and the policy object (the law's tables); first_day: decisions t = 0..T−1 in order, each step's slab decoded on "
           "first use (the first decision also loads the compiled kernel); decision: the same day again; "
           f"serve: {bench['n_requests']} round trips through `serve`, a day's steps in order. Wall times; "
           f"{bench['cpu_count']} cores, load average {bench['load_average_start'][0]:.2f} at start, "
           f"{bench['load_average_end'][0]:.2f} at end (other processes share the machine).")
    files = list(write_table(out_dir / "policy_file_benchmark", bench["rows"], columns=COLUMNS, preamble=pre))
    files.append(write_json(out_dir / "policy_file_benchmark.json", bench, profile=bench["profile"]))
    return files


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", choices=["quick", "paper"], default="quick")
    ap.add_argument("--strategy", nargs="+", choices=["sdpo", "sdpa"], default=["sdpo", "sdpa"])
    ap.add_argument("--requests", type=int, default=2000, help="round trips through serve (default: beyond a day)")
    args = ap.parse_args(argv)
    bench = run_benchmark(args.profile, args.strategy, args.requests)
    files = write_benchmark(bench, paths.figures_dir(args.profile))
    print("\n" + markdown_table(bench["rows"], COLUMNS) + "".join(f"\nwrote {f}" for f in files))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
