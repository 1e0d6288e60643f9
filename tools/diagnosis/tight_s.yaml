# tight_s in lookahead_blind's 0.03 m/s side current taken apart: nominal water, the density error
# alone, the noise alone, both (the case itself), and a slower current:
#   torchagent evaluate tools/diagnosis/tight_s.yaml -o runs/diagnosis/tight_s --methods adaptive reoptimize
reoptimize:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
cases:
  - {name: tight_s_side, scene: ../../scenes/tight_s.yaml, current: [0.0, 0.03, 0.0]}
  - {name: tight_s_side_02, scene: ../../scenes/tight_s.yaml, current: [0.0, 0.02, 0.0]}
  - {name: tight_s_dense_noise, scene: ../../scenes/tight_s.yaml, current: [0.0, 0.03, 0.0], truth: {density: 1173}, observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 23}}
  - {name: tight_s_dense, scene: ../../scenes/tight_s.yaml, current: [0.0, 0.03, 0.0], truth: {density: 1173}}
  - {name: tight_s_noise, scene: ../../scenes/tight_s.yaml, current: [0.0, 0.03, 0.0], observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 23}}
