# A 3D climbing turn: the path turns left while it rises.
agent: agents/jellyfish.yaml
water:
  density: 1020.0
  current: [0.0, 0.0, 0.0]
path:
  control_points: [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.6, 0.5, 0.4], [1.8, 1.2, 1.0]]
sim: {dt: 0.0333, steps_per_cycle: 60, resolution: 4}
optimizer: {method: mgg, mgg: {population: 50, children: 40, generations: 500, crossover_rate: 0.85, mutation_rate: 0.05, alpha: 0.1}}
planner: {max_cycles: 40, end_distance: 0.5}
seed: 3
