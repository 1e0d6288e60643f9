# A climbing spiral: three quarters of a turn to the left while rising 1.5 m.
agent: agents/jellyfish.yaml
water: {density: 1020.0, current: [0.0, 0.0, 0.0]}
path:
  control_points: [[0.0, 0.0, 0.0], [2.4, 0.0, 0.4], [2.4, 2.4, 1.0], [0.0, 1.8, 1.5]]
sim: {dt: 0.0333, steps_per_cycle: 60, resolution: 4}
optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
planner: {max_cycles: 150, end_distance: 0.5}
seed: 7
