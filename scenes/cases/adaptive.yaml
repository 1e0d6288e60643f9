# Evaluation of the adaptive controller (torchagent evaluate scenes/cases/adaptive.yaml -o runs/eval).
# Currents are 0.2-0.4 times the agent's own full-stroke speed (about 0.1 m/s). held_out marks a
# current (speed or direction) or a path shape that the shipped library was not built for.
plan:                 # (a) the still-water plan that is replayed: its search
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
reoptimize:           # (d) the search told the true current, every cycle
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
refine: 2005          # (c) rollouts of the refine search per cycle: a tenth of the paper's 20,050
cases:
  - {name: side, scene: ../long_straight.yaml, current: [0.0, 0.03, 0.0]}
  - {name: head, scene: ../long_straight.yaml, current: [-0.03, 0.0, 0.0]}
  - {name: below, scene: ../long_straight.yaml, current: [0.0, 0.0, 0.03]}
  - {name: oblique, scene: ../long_straight.yaml, current: [0.02, 0.025, -0.015], held_out: true}
  - name: switch      # a side current that switches to the other side after 20 s
    scene: ../long_straight.yaml
    current: [{t: 0, velocity: [0.0, 0.03, 0.0]}, {t: 20, velocity: [0.0, 0.03, 0.0]}, {t: 21, velocity: [0.0, -0.03, 0.0]}]
  - name: reverse     # a tail current that turns into a head current after 20 s
    scene: ../long_straight.yaml
    current: [{t: 0, velocity: [0.03, 0.0, 0.0]}, {t: 20, velocity: [0.03, 0.0, 0.0]}, {t: 21, velocity: [-0.03, 0.0, 0.0]}]
  - {name: sharp_side, scene: ../paper_sharp.yaml, current: [0.0, 0.025, 0.0], held_out: true}
  - {name: climb_oblique, scene: ../climb.yaml, current: [0.015, -0.02, 0.01], held_out: true}
