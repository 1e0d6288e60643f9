# A straight path past a vortex beside it (a head current of about 4 cm/s where it passes closest).
# A Lamb-Oseen vortex 0.7 m off the path (circulation -0.18 m^2/s, core 0.4 m): the water meets the
# agent head on where the path passes closest, draws it towards the vortex before and pushes it
# away after. The shipped library's currents go to 0.055 m/s.
agent: agents/jellyfish.yaml
water:
  density: 1020.0
  current: {field: vortex, center: [1.6, 0.7, 0.0], axis: [0, 0, 1], circulation: -0.18, core_radius: 0.4}
path:
  control_points: [[0.0, 0.0, 0.0], [1.07, 0.0, 0.0], [2.13, 0.0, 0.0], [3.2, 0.0, 0.0]]
sim: {dt: 0.0333, steps_per_cycle: 60, resolution: 4}
optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
planner: {max_cycles: 40, end_distance: 0.5}
seed: 11
