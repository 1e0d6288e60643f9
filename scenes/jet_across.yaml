# A straight path through a jet across it (4.5 cm/s on its axis, across the path halfway).
# A Gaussian jet along +y, width 0.35 m (less than the body's length): the body feels the side
# current rise and fall within a cycle or two, and its front and back feel different water.
agent: agents/jellyfish.yaml
water:
  density: 1020.0
  current: {field: jet, origin: [1.6, 0.0, 0.0], direction: [0, 1, 0], speed: 0.045, width: 0.35}
path:
  control_points: [[0.0, 0.0, 0.0], [1.07, 0.0, 0.0], [2.13, 0.0, 0.0], [3.2, 0.0, 0.0]]
sim: {dt: 0.0333, steps_per_cycle: 60, resolution: 4}
optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
planner: {max_cycles: 40, end_distance: 0.5}
seed: 12
