reoptimize:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 50}}
cases:
  - {name: side_dense_noise, scene: ../../scenes/long_straight.yaml, current: [0.0, 0.035, 0.0], truth: {density: 1173}, observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 11}}
