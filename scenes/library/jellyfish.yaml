# Build spec of the first third of the shipped default library, controllers/libraries/jellyfish.npz
# (the cells that set off; jellyfish_cruise.yaml and jellyfish_coast.yaml hold those under way):
#   torchagent library build scenes/library/jellyfish.yaml -o runs/start.npz
#   torchagent library merge runs/start.npz runs/cruise.npz runs/coast.npz -o controllers/libraries/jellyfish.npz
# Cells: still water and currents of 0.03 and 0.055 m/s (0.29 and 0.53 times the agent's own
# full-stroke speed, about 0.1 m/s) from 14 directions in 3D; a straight path, turns left, right,
# up and down at two curvatures and two S-curves; starts on the path at rest and off it (up to
# half a body length aside, 45 degrees off the tangent, moving at up to 5 cm/s).
agent: ../agents/jellyfish.yaml
water: {density: 1020.0}
sim: {dt: 0.0333, steps_per_cycle: 60, resolution: 4, integrator: heun, dtype: float32}
optimizer:
  method: cmaes                         # 1,000 rollouts a cycle beat the paper GA's 20,050 (docs/benchmarks.md)
  cmaes: {population: 40, generations: 25, sigma0: 0.3}
planner: {max_cycles: 4, end_distance: 0.5}   # cycles swum per cell: each one an entry
sweep:
  currents:
    speeds: [0.03, 0.055]               # m/s; still water is always in
    directions: 14                      # the 6 axis directions and the 8 cube diagonals
  paths:
    shapes: [straight, left, right, up, down, s_left, s_up]
    curvatures: [0.3, 0.6]              # 1 / body length
    length: 3.0                         # body lengths
  starts:
    perturbed: 1                        # random starts off the path per combination, besides the one on it
    offset: 0.5                         # body lengths, at most
    heading: 45.0                       # degrees off the tangent, at most
    speed: 0.05                         # m/s, at most
  sample: 0                             # 0: every combination
  seed: 0
  shard_size: 25                        # cells searched together: 25 x 40 candidates = batches of 1,000
  compile: true
