# Build spec of the cruise third of the shipped default library (docs/library.md "The shipped libraries"):
#   torchagent library build scenes/library/jellyfish_cruise.yaml -o runs/cruise.npz
#   torchagent library merge runs/start.npz runs/cruise.npz runs/coast.npz -o controllers/libraries/jellyfish.npz
# The first third (scenes/library/jellyfish.yaml) starts every cell from rest or a slow start off
# the path, so it knows setting off and recovering, not a swimmer under way. These cells start
# under way: near the path (up to 0.15 BL aside, 15 degrees off the tangent, rolled by any angle
# about the axis), drifting back at 0.013-0.055 m/s as a cruising jellyfish does at a cycle's
# start (0.03-0.13 BL a cycle), sliding sideways at up to 0.02 m/s and turning at up to
# 0.025 rad/s (0.05 rad a cycle). The bell's symmetries fold left into right, up and down, so
# straight, left and S-left paths stand for all of them.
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
    on_path: false                      # the first third has them
    perturbed: 0
    cruise: {count: 3, offset: 0.15, heading: 15.0, speed: [-0.055, -0.013], drift: 0.02, spin: 0.025}
  sample: 0
  seed: 100000                          # cells' seeds differ from the first half's
  shard_size: 25
  compile: true
