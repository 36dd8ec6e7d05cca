"""The record of notebook 01: the reference case beside the paper's figures (paper §II-D, §V-A).

The notebook computes Euler's error and where it sits in its own cells; this module only
tabulates the reference day against the calibration's targets and writes the record.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from ems_core import dynamics, outputs, paper
from ems_core.calibration import ACCEPTED_TOLERANCE, ReferenceTargets, reference_figures
from ems_core.station import Station

_NAMES = {
    "mean_pm10_ugm3": "daily mean PM10 (µg/m³)",
    "max_pm10_ugm3": "daily max PM10 (µg/m³)",
    "energy_kwh": "station consumption (kWh)",
    "cost_eur": "its cost (€)",
}


def reference_case_rows(station: Station) -> list[dict]:
    """The reference day's four figures beside the paper's, with the calibration's tolerance, one row a figure.

    The columns: ``figure``, ``paper``, ``ours`` (rounded to 3 decimals), ``tolerance`` and
    ``within`` (µg/m³, kWh or €, as the figure's name says).
    """
    fig = reference_figures(station)
    targets, tol = ReferenceTargets(), ACCEPTED_TOLERANCE
    return [
        {
            "figure": _NAMES[k],
            "paper": getattr(targets, k),
            "ours": round(v, 3),
            "tolerance": getattr(tol, k),
            "within": abs(v - getattr(targets, k)) <= getattr(tol, k),
        }
        for k, v in asdict(fig).items()
    ]


def write_reference_case(station: Station, out_dir: Path, profile: str, euler: dynamics.EulerError) -> dict:
    """Write ``reference_case.json`` and ``reference_case.{csv,md}`` into ``out_dir`` (which must exist).

    Parameters
    ----------
    profile : str
        The profile's name, recorded in the JSON's header.
    euler : dynamics.EulerError
        Euler's error against the adaptive solver, from :func:`ems_core.dynamics.euler_error`.

    Returns
    -------
    dict
        The JSON's data: the reference day's figures, Euler's error (%) beside the paper's, and
        the station's calibration record.
    """
    out_dir = Path(out_dir)
    paper_mean, paper_std = paper.EULER_ERROR_PCT
    data = asdict(reference_figures(station))
    data["euler_vs_adaptive"] = {
        "mean_relative_error_pct": euler.mean_relative_error_pct,
        "std_relative_error_pct": euler.std_relative_error_pct,
        "max_relative_error_pct": euler.max_relative_error_pct,
        "method": f"scipy solve_ivp {euler.method}, rtol=atol=1e-10, restarted at each step",
        "paper_mean_pct": paper_mean,
        "paper_std_pct": paper_std,
    }
    data["calibration"] = dict(station.calibration)
    outputs.write_json(out_dir / "reference_case.json", data, profile=profile, station=station.name)
    rows = reference_case_rows(station)
    rows.append(
        {
            "figure": "forward Euler vs adaptive solver, mean ± std relative error (%)",
            "paper": f"{paper_mean} ± {paper_std}",
            "ours": f"{euler.mean_relative_error_pct:.2f} ± {euler.std_relative_error_pct:.2f}",
            "tolerance": "reported",
            "within": "",
        }
    )
    outputs.write_table(out_dir / "reference_case", rows)
    return data
