# A zig-zag: left, right and back onto the line over 4.5 m (two bends of opposite hand).
agent: agents/jellyfish.yaml
water: {density: 1020.0, current: [0.0, 0.0, 0.0]}
path:
  control_points: [[0.0, 0.0, 0.0], [1.5, 1.2, 0.0], [3.0, -1.2, 0.0], [4.5, 0.0, 0.0]]
sim: {dt: 0.0333, steps_per_cycle: 60, resolution: 4}
optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
planner: {max_cycles: 150, end_distance: 0.5}
seed: 8
