# A descending right turn, about 4 BL: down and round to the right at once (for growing libraries).
agent: agents/jellyfish.yaml
water: {density: 1020.0, current: [0.0, 0.0, 0.0]}
path:
  control_points: [[0.0, 0.0, 0.0], [1.2, 0.0, -0.2], [2.2, -0.6, -0.8], [2.6, -1.8, -1.4]]
sim: {dt: 0.0333, steps_per_cycle: 60, resolution: 4}
optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
planner: {max_cycles: 50, end_distance: 0.5}
seed: 7
