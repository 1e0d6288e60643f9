# A second held-out set for the escalation over the next cycles, written and committed before
# the changes it checks were tried (lookahead.yaml's strong currents were used to choose the
# look-ahead's design, so they no longer test it blind). Other paths than lookahead.yaml's:
# strong currents of 0.045-0.055 m/s on turns and bends in the water the controllers believe,
# and a truth unlike the belief (density +-15%, the drag table +20%) with robust.yaml's noise.
#   torchagent evaluate scenes/cases/lookahead_blind.yaml -o runs/lookahead_blind --methods adaptive
plan:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
reoptimize:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
refine: 2005
cases:
  - {name: u_side_strong, scene: ../u_turn.yaml, current: [0.0, 0.05, 0.0], held_out: true}
  - {name: zigzag_head_strong, scene: ../zigzag.yaml, current: [-0.045, 0.0, 0.0], held_out: true}
  - {name: s_bend_side_strong, scene: ../s_bend.yaml, current: [0.0, -0.05, 0.0], held_out: true}
  - {name: straight_oblique_strong, scene: ../long_straight.yaml, current: [0.03, -0.04, 0.0], held_out: true}
  - name: side_drag_noise_fast
    scene: ../long_straight.yaml
    current: [0.0, 0.045, 0.0]
    truth: {drag_scale: 1.2}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 21}
    held_out: true
  - name: head_light_noise
    scene: ../long_straight.yaml
    current: [-0.035, 0.0, 0.0]
    truth: {density: 867}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 22}
    held_out: true
  - name: tight_s_dense_noise
    scene: ../tight_s.yaml
    current: [0.0, 0.03, 0.0]
    truth: {density: 1173}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 23}
    held_out: true
