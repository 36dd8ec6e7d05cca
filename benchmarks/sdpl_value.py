"""Does a smoothed braking level recover value of information? SDPL against SDPO and SDPA.

    NUMBA_NUM_THREADS=1 nice -n 10 .venv/bin/python benchmarks/sdpl_value.py --profile quick|paper \\
        [--n 300] [--settings default,ar0.99] [--pm10-price 0.001] [--control]

For each braking setting (``benchmarks/sdpa_oracle.py``'s ``SETTINGS``), SDPO,
SDPA and SDPL (``ems_core.beyond.sdpl``) are built on the generator's
optimization set (the profile's) and played on ``--n`` sealed assessment
scenarios of the same generator. Writes ``sdpl_value.md/.csv/.json`` to
``paths.figures_dir(profile)``: the paired differences of the daily criterion
(money + λ·PM10) with their 95 % Student intervals and win counts, and the
level law's fitted β and γ. ``--control`` also plays SDPL on the memoryless
control of its law (``ems_core.beyond.sdpl.memoryless``: γ = 0, each step's
empirical marginal whatever the level), column ``sdpl_gamma0_minus_sdpo_eur``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ems_core.beyond import oracle, paths
from ems_core.outputs import markdown_table, write_json, write_table
from ems_core.profiles import get_profile
from ems_core.sdp import build_sdpa_policy, build_sdpo_policy
from ems_core.beyond.sdpl import build_sdpl_policy, memoryless
from ems_core.station import default_station

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sdpa_oracle import SETTINGS, default_pm10_price  # noqa: E402


def run(profile_name: str, n: int, settings: list[str], pm10_price: float | None, log=print,
        control: bool = False) -> list[dict]:
    profile = get_profile(profile_name)
    rows = []
    for name in settings:
        changes = dict(SETTINGS[name])
        if pm10_price is not None:
            changes["objective__pm10_price_eur_m3_per_ug"] = pm10_price
        station = default_station().replace(**changes)
        t0 = time.perf_counter()
        opt, ass = oracle.generator_sets(station, profile, n)
        built = {}
        for key, build in (("sdpo", lambda: build_sdpo_policy(station, profile, opt, cache=False)),
                           ("sdpa", lambda: build_sdpa_policy(station, profile, opt, cache=False)),
                           ("sdpl", lambda: build_sdpl_policy(station, profile, opt))):
            tb = time.perf_counter()
            pol = build()
            built[key] = (pol, time.perf_counter() - tb)
        law = built["sdpl"][0].law
        if control:
            built["sdpl_gamma0"] = (build_sdpl_policy(station, profile, opt, law=memoryless(law, opt)), 0.0)
        obj = {k: oracle.play(station, p, ass)["objective_eur"] for k, (p, _) in built.items()}
        row = {"setting": name, "n": ass.n, "sdpl_beta": law.beta, "sdpl_gamma": law.gamma,
               "sdpo_objective_eur": float(obj["sdpo"].mean())}
        for a, b in (("sdpa", "sdpo"), ("sdpl", "sdpo"), ("sdpl", "sdpa")):
            d = oracle.paired_difference(obj[a], obj[b])
            row.update({f"{a}_minus_{b}_eur": d.mean_diff, f"{a}_minus_{b}_ci95_low_eur": d.ci_low,
                        f"{a}_minus_{b}_ci95_high_eur": d.ci_high, f"{a}_wins_vs_{b}": d.a_wins})
        if control:
            d = oracle.paired_difference(obj["sdpl_gamma0"], obj["sdpo"])
            row.update(sdpl_gamma0_minus_sdpo_eur=d.mean_diff, sdpl_gamma0_minus_sdpo_ci95_low_eur=d.ci_low,
                       sdpl_gamma0_minus_sdpo_ci95_high_eur=d.ci_high)
        row.update({f"{k}_build_s": s for k, (_, s) in built.items() if k != "sdpl_gamma0"})
        rows.append(row)
        log(f"{name:8s} SDPA − SDPO {row['sdpa_minus_sdpo_eur']:+.4f} €, SDPL − SDPO {row['sdpl_minus_sdpo_eur']:+.4f} € "
            f"[{row['sdpl_minus_sdpo_ci95_low_eur']:+.4f}, {row['sdpl_minus_sdpo_ci95_high_eur']:+.4f}], "
            f"SDPL wins {row['sdpl_wins_vs_sdpo']}/{n}  β = {law.beta}, γ = {law.gamma:.3f}  ({time.perf_counter() - t0:.0f} s)")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", choices=["quick", "paper"], default="quick")
    ap.add_argument("--n", type=int, default=300, help="assessment scenarios per setting")
    ap.add_argument("--settings", default="default,ar0.99", help=f"comma-separated, among {sorted(SETTINGS)}")
    ap.add_argument("--pm10-price", type=float, default=None, help="λ (default: as benchmarks/sdpa_oracle.py)")
    ap.add_argument("--control", action="store_true", help="also SDPL on the memoryless control of its law")
    args = ap.parse_args(argv)
    settings = [s for s in args.settings.split(",") if s]
    unknown = sorted(set(settings) - set(SETTINGS))
    if unknown:
        ap.error(f"unknown settings {unknown}: expected among {sorted(SETTINGS)}")
    lam, lam_source = (args.pm10_price, "--pm10-price") if args.pm10_price is not None else default_pm10_price()
    t0 = time.perf_counter()
    rows = run(args.profile, args.n, settings, lam, log=lambda s: print(s, flush=True), control=args.control)
    command = "benchmarks/sdpl_value.py " + " ".join(sys.argv[1:] if argv is None else argv)
    d = paths.figures_dir(args.profile)
    note = (f"SDPL (smoothed braking level) against SDPO and SDPA on the station's generator, profile "
            f"{args.profile}, {args.n} sealed assessment scenarios per row; λ = {lam} ({lam_source}). "
            f"Written by `{command}`.")
    files = list(write_table(d / "sdpl_value", rows, digits=3, preamble=note))
    files.append(write_json(d / "sdpl_value.json", {"rows": rows}, profile=args.profile, command=command,
                            n_assessment=args.n, settings={k: SETTINGS[k] for k in settings}, pm10_price=lam,
                            pm10_price_source=lam_source, scenario_seed=get_profile(args.profile).scenarios.seed,
                            wall_s=time.perf_counter() - t0))
    print()
    print(markdown_table(rows))
    for f in files:
        print("wrote", f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
