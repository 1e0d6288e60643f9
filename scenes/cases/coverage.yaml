# Situations the shipped library was not built for: new path shapes (a U-turn, a
# climbing spiral, a zig-zag, a tight S) and currents up to 0.06 m/s (the library's fastest is
# 0.055), some of them switching.
#   torchagent evaluate scenes/cases/coverage.yaml -o runs/coverage
plan:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
reoptimize:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
refine: 2005
cases:
  - {name: u_side, scene: ../u_turn.yaml, current: [0.0, 0.03, 0.0], held_out: true}
  - {name: u_head, scene: ../u_turn.yaml, current: [-0.04, 0.0, 0.0], held_out: true}
  - {name: spiral_down, scene: ../spiral.yaml, current: [0.0, 0.0, -0.03], held_out: true}
  - {name: zigzag_side, scene: ../zigzag.yaml, current: [0.0, 0.04, 0.0], held_out: true}
  - {name: tight_s_head, scene: ../tight_s.yaml, current: [-0.03, 0.0, 0.0], held_out: true}
  - {name: straight_fast, scene: ../long_straight.yaml, current: [0.0, 0.06, 0.0], held_out: true}
  - name: straight_swing   # a strong oblique current that swings to the other side after 20 s
    scene: ../long_straight.yaml
    held_out: true
    current: [{t: 0, velocity: [0.03, 0.04, 0.0]}, {t: 20, velocity: [0.03, 0.04, 0.0]}, {t: 22, velocity: [0.0, -0.05, 0.02]}]
  - name: u_switch         # a side current that turns into a head current after 16 s
    scene: ../u_turn.yaml
    held_out: true
    current: [{t: 0, velocity: [0.0, -0.03, 0.0]}, {t: 16, velocity: [0.0, -0.03, 0.0]}, {t: 18, velocity: [-0.035, 0.0, 0.0]}]
  - {name: sharp_fast, scene: ../paper_sharp.yaml, current: [0.0, 0.045, 0.0], held_out: true}
