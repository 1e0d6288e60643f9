# A straight path across a steady side current of 2 cm/s (about a third of the agent's speed):
# the agent must crab into the current to stay on the path.
agent: agents/jellyfish.yaml
water:
  density: 1020.0
  current: [0.0, 0.02, 0.0]
path:
  control_points: [[0.0, 0.0, 0.0], [0.8, 0.0, 0.0], [1.6, 0.0, 0.0], [2.4, 0.0, 0.0]]
sim: {dt: 0.0333, steps_per_cycle: 60, resolution: 4}
optimizer: {method: mgg, mgg: {population: 50, children: 40, generations: 500, crossover_rate: 0.85, mutation_rate: 0.05, alpha: 0.1}}
planner: {max_cycles: 40, end_distance: 0.5}
seed: 4
