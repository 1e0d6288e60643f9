reoptimize:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
cases:
  - {name: zigzag_side, scene: ../../scenes/zigzag.yaml, current: [0.0, 0.04, 0.0], held_out: true}
