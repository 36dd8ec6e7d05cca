"""The value-of-information oracle for SDPA: SDPA against SDPO on braking drawn from SDPA's own law.

    NUMBA_NUM_THREADS=1 nice -n 10 .venv/bin/python benchmarks/sdpa_oracle.py --profile quick|paper \\
        [--n 300] [--settings default,uncalibrated,ar0.99,sd0.3] [--pm10-price 0.001]

For each braking setting of the station (``SETTINGS``: the default station; the
project's first, uncalibrated generator; the same with receptivity AR 0.99, and
with receptivity sd 0.3), the optimizers' log-AR(1)
is fitted on the generator's optimization set (the profile's), and two sources
of scenarios are compared, each with its own sealed pair of sets:

* ``generator``: the station's generator (``ems_core.scenarios``), the profile's
  optimization set and ``--n`` assessment scenarios;
* ``oracle``: the fitted law itself as a Markov chain in W (``ems_core.beyond.oracle``),
  an optimization set of the profile's size and ``--n`` assessment scenarios.

On each, SDPO and SDPA are built on the optimization set (the profile's grids,
the laws refitted there) and played on the assessment set. Writes to
``paths.figures_dir(profile)`` (paper: ``figures/``; quick: ``build/quick/figures/``):

* ``sdpa_oracle.md/.csv``: SDPA − SDPO on the daily criterion (money + λ·PM10)
  with its paired 95 % Student interval, the win counts, the differences in
  wasted braking and battery-shift saving, and SDPA's forecast of its own cost
  ``V_0(s_0, c_0, w_0)`` minus the realized criterion;
* ``sdpa_oracle_conditional_means.md/.csv``: ``E[W_{t+k} | W_t in a band]`` under
  the law and in each source's assessment set;
* ``sdpa_oracle.json``: both tables and the run's settings.

λ defaults to the one the paper-profile assessment chose (``figures/pm10_price_choice.json``)
when that file exists, else the station's own.

``--former-w-grid`` solves SDPA on the w grid the project used before the oracle
(0 and quantiles at levels uniform on [0, 1]: the sample's minimum and maximum
positive values among the points) and writes ``sdpa_oracle_former_w_grid.*``
instead (not the conditional means, which the grid does not change), for the comparison in
docs/sdpa_oracle.md.
"""

from __future__ import annotations

import argparse
import sys
import time

from ems_core.beyond import oracle, paths
from ems_core.outputs import markdown_table, read_json, write_json, write_table
from ems_core.profiles import get_profile
from ems_core.station import default_station

#: The project's first braking generator (examples/braking_uncalibrated.toml), before the default
#: station's was calibrated: the cases of the value-of-information issue are variations of it.
_FIRST = {"braking__event_median_kwh": 1.5, "braking__event_sigma_log": 0.35,
          "braking__receptivity_ar": 0.9, "braking__receptivity_sd": 0.15}
#: name -> Station.replace changes of the default station's braking section
SETTINGS = {
    "default": {},  # the default station as shipped
    "uncalibrated": dict(_FIRST),
    "ar0.99": dict(_FIRST, braking__receptivity_ar=0.99),  # strongly persistent receptivity
    "sd0.3": dict(_FIRST, braking__receptivity_sd=0.3),  # a wider day-to-day spread
}

COLUMNS = ["setting", "source", "fitted_a", "n", "daily_braking_kwh", "daily_braking_sd_kwh", "sdpo_objective_eur",
           "sdpa_minus_sdpo_eur", "ci95_low_eur", "ci95_high_eur", "sdpa_wins", "sdpo_wins",
           "sdpa_minus_sdpo_wasted_kwh", "sdpa_minus_sdpo_battery_shift_eur", "sdpa_v0_minus_realized_eur",
           "sdpa_v0_minus_realized_ci95_low_eur", "sdpa_v0_minus_realized_ci95_high_eur", "n_w"]


def former_braking_grid(samples_kwh, n_w: int):
    """The w grid before the oracle: 0 and quantiles at levels linspace(0, 1, n_w − 1) of the positives."""
    import numpy as np

    w = np.asarray(samples_kwh, dtype=float).ravel()
    pos = w[w > 0]
    return np.unique(np.concatenate([[0.0], np.quantile(pos, np.linspace(0.0, 1.0, n_w - 1))]))


def default_pm10_price() -> tuple[float | None, str]:
    path = paths.PAPER_FIGURES_DIR / "pm10_price_choice.json"
    if path.is_file():
        return float(read_json(path)["pm10_price"]), "figures/pm10_price_choice.json"
    return None, "the station's own"


def run(profile_name: str, n: int, settings: list[str], pm10_price: float | None, log=print) -> dict:
    profile = get_profile(profile_name)
    rows, cond_rows = [], []
    for name in settings:
        changes = dict(SETTINGS[name])
        if pm10_price is not None:
            changes["objective__pm10_price_eur_m3_per_ug"] = pm10_price
        station = default_station().replace(**changes)
        t0 = time.perf_counter()
        gen_opt, gen_ass = oracle.generator_sets(station, profile, n)
        law, orc_opt, orc_ass = oracle.fitted_oracle_sets(station, profile, n, fit_set=gen_opt)
        for source, (opt, ass) in (("generator", (gen_opt, gen_ass)), ("oracle", (orc_opt, orc_ass))):
            r = oracle.compare_sdpa_sdpo(station, profile, opt, ass, cache=False)
            lo, hi = r.pop("sdpa_v0_minus_realized_ci95_eur")
            r.update(sdpa_v0_minus_realized_ci95_low_eur=lo, sdpa_v0_minus_realized_ci95_high_eur=hi)
            row = {"setting": name, "source": source, **r}
            rows.append({c: row[c] for c in COLUMNS})
            log(f"{name:8s} {source:9s} a = {r['fitted_a']:.3f}  SDPA − SDPO = {r['sdpa_minus_sdpo_eur']:+.4f} € "
                f"[{r['ci95_low_eur']:+.4f}, {r['ci95_high_eur']:+.4f}]  SDPA wins {r['sdpa_wins']}/{r['n']}  "
                f"V0 − realized {r['sdpa_v0_minus_realized_eur']:+.3f} €  ({time.perf_counter() - t0:.0f} s)")
        for c in oracle.conditional_means(law, {"oracle": orc_ass, "generator": gen_ass}):
            cond_rows.append({"setting": name, "fitted_a": law.a, **c})
    return {"rows": rows, "conditional_means": cond_rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", choices=["quick", "paper"], default="quick")
    ap.add_argument("--n", type=int, default=300, help="assessment scenarios per setting and source")
    ap.add_argument("--settings", default=",".join(SETTINGS), help=f"comma-separated, among {sorted(SETTINGS)}")
    ap.add_argument("--pm10-price", type=float, default=None, help="λ (default: see the module docstring)")
    ap.add_argument("--former-w-grid", action="store_true", help="SDPA on the former w grid (see the docstring)")
    args = ap.parse_args(argv)
    suffix = ""
    if args.former_w_grid:
        from ems_core.sdp import grids

        grids.braking_grid = former_braking_grid
        suffix = "_former_w_grid"
    settings = [s for s in args.settings.split(",") if s]
    unknown = sorted(set(settings) - set(SETTINGS))
    if unknown:
        ap.error(f"unknown settings {unknown}: expected among {sorted(SETTINGS)}")
    lam, lam_source = (args.pm10_price, "--pm10-price") if args.pm10_price is not None else default_pm10_price()
    t0 = time.perf_counter()
    out = run(args.profile, args.n, settings, lam, log=lambda s: print(s, flush=True))
    command = "benchmarks/sdpa_oracle.py " + " ".join(sys.argv[1:] if argv is None else argv)
    d = paths.figures_dir(args.profile)
    note = (f"SDPA against SDPO on the station's generator and on SDPA's own law (ems_core.beyond.oracle), "
            f"profile {args.profile}, {args.n} assessment scenarios per row; λ = {lam} ({lam_source}). "
            f"Written by `{command}`.")
    if args.former_w_grid:
        note += " SDPA on the former w grid (the sample's minimum and maximum positive values among its points)."
    files = list(write_table(d / f"sdpa_oracle{suffix}", out["rows"], digits=3, preamble=note))
    if not args.former_w_grid:  # the grid does not enter the laws or the scenarios
        files += write_table(d / "sdpa_oracle_conditional_means", out["conditional_means"], digits=3,
                             preamble="E[W_{t+k} | W_t in a band of quantile levels of the fitted positives], kWh: "
                                      f"the fitted law (closed form) and the assessment sets. Written by `{command}`.")
    files.append(write_json(d / f"sdpa_oracle{suffix}.json", out, profile=args.profile, command=command,
                            n_assessment=args.n, former_w_grid=args.former_w_grid,
                            settings={k: SETTINGS[k] for k in settings}, pm10_price=lam, pm10_price_source=lam_source,
                            oracle_seed=oracle.ORACLE_SEED, scenario_seed=get_profile(args.profile).scenarios.seed,
                            wall_s=time.perf_counter() - t0))
    print()
    print(markdown_table(out["rows"]))
    for f in files:
        print("wrote", f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
