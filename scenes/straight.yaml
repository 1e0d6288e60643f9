# A straight path along +x through still water: the simplest scene.
agent: agents/jellyfish.yaml
water:
  density: 1020.0          # kg/m^3, sea water
  current: [0.0, 0.0, 0.0] # m/s
path:
  control_points: [[0, 0, 0], [0.8, 0, 0], [1.6, 0, 0], [2.4, 0, 0]]
sim:
  dt: 0.0333
  steps_per_cycle: 60
  resolution: 4
seed: 0
