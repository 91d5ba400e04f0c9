"""The controller nodes: one Node subclass per file wiring topics, parameters and timers to
one core object, and ``composed_graph`` running several of the graph's nodes in one process.

Importing this package does not import rclpy; each node module does.
"""

NODES = ('dahl_plant', 'trajectory_generator', 'adaptive_dither_pid',
         'inverse_dahl_feedforward')
"""Executables (= node names) of the graph, in start order (the plant first)."""
