"""ems-subway: braking energy storage and ventilation in a subway station.

The reproducible companion of Rigaut, Carpentier, Chancelier, De Lara and Waeytens,
"Stochastic Optimization of Braking Energy Storage and Ventilation in a Subway Station".
Data flows one way::

    station → dynamics → policies → scenarios → laws → {sdp, mpc} → assess → report

docs/architecture.md maps the modules.
"""

__version__ = "0.2.0"
