"""The paper's experiment, end to end: λ, the sealed sets, the assessment, the report.

Notebook 05 and ``python -m ems_core assess`` both call :func:`run`, so the
command line and the notebook produce the same files. The λ rule is in
:mod:`ems_core.tuning`.

Where the report goes (:func:`output_dirs`): only the canonical run (the
shipped station, the profile's own settings, every strategy) writes the
profile's figures folder (``figures/`` for the paper profile). Any other run,
on a subset of strategies, with overridden settings or on another station,
writes a folder of its own under ``build/<profile>/runs/``, so that it can
never replace the committed figures with a partial or different table. The
files of one report are written as one set (:func:`ems_core.outputs.staged`):
all of them, or none.
"""

from __future__ import annotations

from pathlib import Path

from ems_core import assess, fingerprint, outputs, paths, progress, report
from ems_core.profiles import Profile, get_profile, validate_profile
from ems_core.station import Station, default_station
from ems_core.tuning import (  # noqa: F401  (re-exported: the λ rule's public names)
    LAMBDA_GRID,
    N_TUNING,
    PM10_TOLERANCE_UGM3,
    LambdaChoice,
    choose_pm10_price,
    tuned_station,
    with_pm10_price,
)


def is_canonical(profile: Profile, station: Station | None, strategies) -> bool:
    """True for the run whose report is the profile's published one."""
    from ems_core.profiles import PROFILES

    return (PROFILES.get(profile.name) == profile and list(strategies) == list(assess.STRATEGIES)
            and (station is None or station.to_dict() == default_station().to_dict()))


def output_dirs(profile: Profile, station: Station | None, strategies) -> tuple[Path, Path]:
    """(figures folder, exports folder) of a run; see the module docstring.

    A run of the profile's own settings and every strategy on another station writes
    that station's folder, :func:`ems_core.paths.figures_dir` ``(profile, station.run_tag)``,
    the folder its notebooks write too; any other partial run gets a folder of its own.
    """
    from ems_core.profiles import PROFILES

    st = station or default_station()
    strategies, _ = assess.applicable_strategies(st, strategies)
    whole = (PROFILES.get(profile.name) == profile
             and list(strategies) == assess.applicable_strategies(st)[0])
    if whole:
        figures = paths.figures_dir(profile.name, st.run_tag)
        base = figures.parent if st.run_tag else paths.BUILD_DIR / profile.name
        return figures, base / "exports"
    tag = f"{st.run_tag or 'default'}-{fingerprint.digest(st.to_dict(), profile.describe(), list(strategies), length=8)}"
    base = paths.BUILD_DIR / profile.name / "runs" / tag
    return base / "figures", base / "exports"


#: the cache folders an assessment writes (under ``paths.cache_dir(profile)``): the sealed sets, the
#: λ sweep's chunks and choice, the value functions, the assessment's chunks
CACHE_KINDS = ("scenarios", "tuning", "sdp", "assess")


def check_output_folders(profile: Profile, station: Station | None, strategies) -> tuple[Path, Path]:
    """Every folder the run writes, checked writable before any work; returns (figures, exports).

    The cache folders of :data:`CACHE_KINDS` and the run folders already in them (a rerun writes
    into its own), then the report's two folders. An :class:`ems_core.outputs.OutputError` names
    the first that cannot be written (a read-only build folder used to do all the cached work and
    fail at the report).
    """
    cache = paths.BUILD_DIR / "cache" / profile.name
    kinds = [cache / k for k in CACHE_KINDS]
    outputs.check_writable(*kinds)
    outputs.check_writable(*(d for k in kinds for d in sorted(k.iterdir()) if d.is_dir()))
    try:
        figures, exports = output_dirs(profile, station, strategies)
    except OSError as e:  # output_dirs creates the profile's figures folder
        raise outputs.OutputError(e.errno, f"cannot write into {e.filename} ({e.strerror})") from None
    if figures.is_relative_to(paths.BUILD_DIR):
        outputs.check_writable(figures, exports)
    else:  # figures/ of the paper profile: EMS_SUBWAY_BUILD_DIR does not move it
        outputs.check_writable(figures, exports, hint="make it writable")
    return figures, exports


def run(
    profile: str | Profile,
    *,
    strategies=tuple(assess.STRATEGIES),
    executor: str = "process",
    n_workers: int | None = None,
    scheduler: str | None = None,
    station: Station | None = None,
) -> tuple[Station, assess.AssessmentResult, dict]:
    """Tune λ, run every strategy on the sealed assessment set, write the report.

    Every argument is checked before any computation starts (an unknown
    strategy, a worker count below one, a dask scheduler that does not answer,
    a setting out of range, a folder to write that cannot be written).
    The reference is added to ``strategies`` if it is not among them: every saving
    is measured against it (the report says so).
    """
    from ems_core.scenarios import load_or_make_sets

    profile = validate_profile(get_profile(profile) if isinstance(profile, str) else profile)
    strategies, reference_added = assess.with_reference(assess.validate_strategies(strategies))
    if reference_added:
        progress.note("adding the reference to the strategies: every saving is measured against it")
    if scheduler is not None:
        executor = "dask"
    assess.validate_executor(executor, n_workers)
    if scheduler is not None:  # fail in seconds, before the λ sweep, if nobody answers
        client, _ = assess.connect_dask(scheduler, n_workers or 1)
        client.close()
    strategies, why = assess.applicable_strategies(station or default_station(), strategies)
    if why:
        progress.note(f"assessing {why}")
    if not strategies:
        raise ValueError(f"no strategy left to assess on this station ({why})")
    figures, exports = check_output_folders(profile, station, strategies)
    user_station = station
    station, choice = tuned_station(profile, station, executor=executor, n_workers=n_workers, scheduler=scheduler)
    opt, sealed = load_or_make_sets(station, profile)
    from ems_core.mpc import foresight_settings

    # every strategy on every sealed scenario; only the exact MILP check runs on a subsample
    caps = {"foresight_milp": foresight_settings(profile).milp_check_scenarios}
    progress.note(f"assessing {', '.join(strategies)} on {sealed.n:,} sealed scenarios ({executor})")
    res = assess.assess(
        station, profile, sealed.braking_kwh, strategies, executor=executor, n_workers=n_workers,
        scheduler=scheduler, n_scenarios=caps,
    )
    meta = {
        "profile": profile.name,
        "n_assessment": sealed.n,
        "n_optimization": opt.n,
        "seed": profile.scenarios.seed,
        "pm10_price": choice.pm10_price,
        "caps": caps,
        "profile_settings": profile.describe(),
        "canonical": is_canonical(profile, user_station, strategies),
        **({"reference_added": True} if reference_added else {}),
    }
    with outputs.staged(figures, exports) as (out, export_dir):
        outputs.write_table(out / "pm10_price_sweep", choice.sweep)
        outputs.write_json(out / "pm10_price_choice.json", choice.__dict__, profile=profile.name)
        data = report.write_all(station, res, out, meta, export_dir=export_dir,
                                controls_label=paths.relative_to_project(exports / "controls.npz"))
    progress.note(f"report written to {paths.relative_to_project(figures)}")
    for w in data["fault_warnings"]:
        progress.note(f"WARNING, solver faults: {w}")
    return station, res, data
