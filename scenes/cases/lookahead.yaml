# Held out for a controller that looks more than one cycle ahead: strong currents in nominal
# water, and a model error together with sensor noise, on the 12 BL path. Written before any
# setting was tuned on them; tune on adaptive.yaml and check here.
#   torchagent evaluate scenes/cases/lookahead.yaml -o runs/lookahead --methods adaptive reoptimize
# Strong side and head currents of 0.045-0.06 m/s (the shipped library's fastest is 0.055) in the
# water the controllers believe; and a truth unlike the belief (density +15% or -15%, the drag
# table +20%) with a side current of 0.03-0.04 m/s and robust.yaml's observation noise.
plan:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
reoptimize:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
refine: 2005
cases:
  - {name: side_strong, scene: ../long_straight.yaml, current: [0.0, 0.05, 0.0]}
  - {name: side_fastest, scene: ../long_straight.yaml, current: [0.0, -0.06, 0.0], held_out: true}
  - {name: head_strong, scene: ../long_straight.yaml, current: [-0.055, 0.0, 0.0]}
  - {name: head_side_strong, scene: ../long_straight.yaml, current: [-0.035, 0.035, 0.0]}
  - name: side_dense_noise
    scene: ../long_straight.yaml
    current: [0.0, 0.035, 0.0]
    truth: {density: 1173}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 11}
  - name: side_drag_noise_strong
    scene: ../long_straight.yaml
    current: [0.0, -0.04, 0.0]
    truth: {drag_scale: 1.2}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 12}
  - name: oblique_light_noise
    scene: ../long_straight.yaml
    current: [0.02, 0.03, -0.015]
    truth: {density: 867}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 13}
