# The paper's first experiment (section 5, Fig. 7a): a gentle turn in still water.
agent: agents/jellyfish.yaml
water:
  density: 1020.0
  current: [0.0, 0.0, 0.0]
path:
  control_points: [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.8, 0.3, 0.0], [2.4, 0.8, 0.0]]
sim: {dt: 0.0333, steps_per_cycle: 60, resolution: 4}
optimizer: {method: mgg, mgg: {population: 50, children: 40, generations: 500, crossover_rate: 0.85, mutation_rate: 0.05, alpha: 0.1}}
planner: {max_cycles: 40, end_distance: 0.5}
seed: 1
