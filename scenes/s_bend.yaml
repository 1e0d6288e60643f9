# An S-bend in the horizontal plane, about 5 BL: swings out to the left and back across (for growing libraries).
agent: agents/jellyfish.yaml
water: {density: 1020.0, current: [0.0, 0.0, 0.0]}
path:
  control_points: [[0.0, 0.0, 0.0], [1.4, 0.9, 0.0], [2.8, -0.9, 0.0], [4.2, 0.0, 0.0]]
sim: {dt: 0.0333, steps_per_cycle: 60, resolution: 4}
optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
planner: {max_cycles: 60, end_distance: 0.5}
seed: 6
