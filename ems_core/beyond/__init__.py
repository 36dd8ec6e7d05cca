"""What goes beyond the paper, apart from its machinery (docs/architecture.md, "The paper and beyond").

* :mod:`~ems_core.beyond.foresight`: the clairvoyant bracket and its exact MILP check;
* :mod:`~ems_core.beyond.sdpl`: SDPL, SDP with the braking's level in the state;
* :mod:`~ems_core.beyond.oracle`: the value of information of SDPA's own law;
* :mod:`~ems_core.beyond.station_file`, :mod:`~ems_core.beyond.traces`,
  :mod:`~ems_core.beyond.policy_file` (its values in :mod:`~ems_core.beyond.policy_values`): the
  file formats (your station, your braking traces, a solved policy).

Nothing in the paper's machinery imports this package; it imports from there.
"""
