# A straight path 12 body lengths (10 m) long along +x, in still water: the evaluation cases'
# straight path (scenes/cases/adaptive.yaml sets its currents).
agent: agents/jellyfish.yaml
water: {density: 1020.0, current: [0.0, 0.0, 0.0]}
path:
  control_points: [[0.0, 0.0, 0.0], [3.36, 0.0, 0.0], [6.72, 0.0, 0.0], [10.08, 0.0, 0.0]]
sim: {dt: 0.0333, steps_per_cycle: 60, resolution: 4}
optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
planner: {max_cycles: 120, end_distance: 0.5}
seed: 5
