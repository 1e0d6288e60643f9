# A tight S: 1.4 m aside within 2 m ahead, the start and end tangents parallel.
agent: agents/jellyfish.yaml
water: {density: 1020.0, current: [0.0, 0.0, 0.0]}
path:
  control_points: [[0.0, 0.0, 0.0], [1.4, 0.0, 0.0], [0.6, 1.4, 0.0], [2.0, 1.4, 0.0]]
sim: {dt: 0.0333, steps_per_cycle: 60, resolution: 4}
optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
planner: {max_cycles: 150, end_distance: 0.5}
seed: 9
