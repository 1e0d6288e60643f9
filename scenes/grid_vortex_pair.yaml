# A straight path between two vortices given as a gridded field (fields/vortex_pair.npz).
# The file is a 23 x 13 x 3 lattice (0.2 m apart along the path and across it) of
# fields/vortex_pair.yaml, made by tools/make_flow_grid.py (its docstring has the command) and read
# trilinearly. The water runs along and across the path at up to 5 cm/s.
agent: agents/jellyfish.yaml
water:
  density: 1020.0
  current: {field: grid, file: fields/vortex_pair.npz}
path:
  control_points: [[0.0, 0.0, 0.0], [1.07, 0.0, 0.0], [2.13, 0.0, 0.0], [3.2, 0.0, 0.0]]
sim: {dt: 0.0333, steps_per_cycle: 60, resolution: 4}
optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
planner: {max_cycles: 40, end_distance: 0.5}
seed: 14
