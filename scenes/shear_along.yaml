# A straight path along a shear layer (a head current that grows to one side, a side current that turns).
# A head current of 2 cm/s on the path that grows by 6 cm/s per metre to one side
# (v_x = -0.02 + 0.06 y), and a side current that turns along the path, from -2.4 cm/s at its
# start to +2.4 cm/s at its end (v_y = 0.015 (x - 1.6)).
agent: agents/jellyfish.yaml
water:
  density: 1020.0
  current: {field: shear, velocity: [-0.02, -0.024, 0.0], gradient: [[0, 0.06, 0], [0.015, 0, 0], [0, 0, 0]]}
path:
  control_points: [[0.0, 0.0, 0.0], [1.07, 0.0, 0.0], [2.13, 0.0, 0.0], [3.2, 0.0, 0.0]]
sim: {dt: 0.0333, steps_per_cycle: 60, resolution: 4}
optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
planner: {max_cycles: 40, end_distance: 0.5}
seed: 13
