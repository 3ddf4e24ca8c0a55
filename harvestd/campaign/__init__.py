"""Simulation campaigns: sweeps of seeded ``harvestd sim`` runs over configuration axes, seeds,
control laws and faults, run as independent tasks on a Dask cluster (docs/campaigns.md).

``spec`` reads and expands the sweep, ``version`` names the code a result came from, ``store``
keeps finished runs by key, ``engine`` runs the rest on the cluster, ``table`` writes the
campaign's Parquet table and ``stats`` and ``figures`` make its report. The engine's modules
import dask and pyarrow (the ``campaign`` extra); ``spec`` and ``stats`` do not.
"""
