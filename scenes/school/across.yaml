# School: a path 0.8 m past vortex_beside's vortex, on its far side (a following current of about 3.5 cm/s).
# One of three scenes swum together (torchagent adapt scenes/school/*.yaml -o runs/school); they
# share vortex_beside's water, agent, sim and planner settings, as a batch must.
agent: ../agents/jellyfish.yaml
water:
  density: 1020.0
  current: {field: vortex, center: [1.6, 0.7, 0.0], axis: [0, 0, 1], circulation: -0.18, core_radius: 0.4}
path:
  control_points: [[0.0, 1.5, 0.0], [1.07, 1.5, 0.0], [2.13, 1.5, 0.0], [3.2, 1.5, 0.0]]
sim: {dt: 0.0333, steps_per_cycle: 60, resolution: 4}
optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
planner: {max_cycles: 40, end_distance: 0.5}
seed: 11
