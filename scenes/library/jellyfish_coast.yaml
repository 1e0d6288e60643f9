# Build spec of the coasting third of the shipped default library (docs/library.md "The shipped libraries"):
#   torchagent library build scenes/library/jellyfish_coast.yaml -o runs/coast.npz
#   torchagent library merge runs/start.npz runs/cruise.npz runs/coast.npz -o controllers/libraries/jellyfish.npz
# Like scenes/library/jellyfish_cruise.yaml, these cells start under way near the path, rolled by
# any angle about the axis, but moving forward at 0-0.1 m/s at the cycle's start (as a swimmer
# whose last power stroke came late in its cycle does: up to 0.24 BL a cycle), sliding sideways
# at up to 0.03 m/s and turning at up to 0.05 rad/s (0.1 rad a cycle).
agent: ../agents/jellyfish.yaml
water: {density: 1020.0}
sim: {dt: 0.0333, steps_per_cycle: 60, resolution: 4, integrator: heun, dtype: float32}
optimizer:
  method: cmaes
  cmaes: {population: 40, generations: 25, sigma0: 0.3}
planner: {max_cycles: 4, end_distance: 0.5}   # cycles swum per cell: each one an entry
sweep:
  currents:
    speeds: [0.03, 0.055]               # m/s; still water is always in
    directions: 14
  paths:
    shapes: [straight, left, s_left]
    curvatures: [0.3, 0.6]              # 1 / body length
    length: 3.0                         # body lengths
  starts:
    on_path: false                      # the first half has them
    perturbed: 0
    cruise: {count: 3, offset: 0.15, heading: 15.0, speed: [0.0, 0.1], drift: 0.03, spin: 0.05}
  sample: 0
  seed: 200000                          # cells' seeds differ from the other thirds'
  shard_size: 25
  compile: true
