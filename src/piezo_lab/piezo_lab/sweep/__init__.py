"""Sweeps and Monte Carlo studies of batch experiments, on this machine or a Dask cluster.

- :mod:`.spec`: the YAML spec (fixed inputs, a grid, seeded distributions), checked and
  expanded into points (flat dicts of inputs).
- :mod:`.point`: a point's hash, its plant/trajectory/controllers, its metrics (one
  ``run_experiment``).
- :mod:`.pmap`: :func:`point_map`, the map-like callable over processes (this process, a local
  Dask cluster, a given cluster) that every sweep uses; scipy's ``workers=`` takes it too.
- :mod:`.store`, :mod:`.runner`: one file per finished point, keyed by its hash; only missing
  points are computed.
- :mod:`.table`, :mod:`.figures`: the results table and the figures.

No rclpy here: a sweep runs the batch engine.
"""
from .pmap import point_map, PointMap
from .runner import run_points, SweepResult
from .spec import load_spec, parse_spec, SpecError, SweepSpec
from .store import Store

__all__ = ['load_spec', 'parse_spec', 'point_map', 'PointMap', 'run_points', 'SpecError',
           'Store', 'SweepResult', 'SweepSpec']
