# robust.yaml's sharp_drag_noise without its noise and at six noise seeds (its own 6, and 106-506):
#   torchagent evaluate tools/diagnosis/sharp_seeds.yaml -o runs/diagnosis/sharp_seeds --methods adaptive
cases:
  - {name: sharp_drag, scene: ../../scenes/paper_sharp.yaml, current: [0.0, 0.025, 0.0], truth: {drag_scale: 0.8}}
  - {name: sharp_drag_noise_6, scene: ../../scenes/paper_sharp.yaml, current: [0.0, 0.025, 0.0], truth: {drag_scale: 0.8}, observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 6}}
  - {name: sharp_drag_noise_106, scene: ../../scenes/paper_sharp.yaml, current: [0.0, 0.025, 0.0], truth: {drag_scale: 0.8}, observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 106}}
  - {name: sharp_drag_noise_206, scene: ../../scenes/paper_sharp.yaml, current: [0.0, 0.025, 0.0], truth: {drag_scale: 0.8}, observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 206}}
  - {name: sharp_drag_noise_306, scene: ../../scenes/paper_sharp.yaml, current: [0.0, 0.025, 0.0], truth: {drag_scale: 0.8}, observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 306}}
  - {name: sharp_drag_noise_406, scene: ../../scenes/paper_sharp.yaml, current: [0.0, 0.025, 0.0], truth: {drag_scale: 0.8}, observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 406}}
  - {name: sharp_drag_noise_506, scene: ../../scenes/paper_sharp.yaml, current: [0.0, 0.025, 0.0], truth: {drag_scale: 0.8}, observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 506}}
