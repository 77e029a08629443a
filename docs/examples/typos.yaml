# Mistakes the schema catches (README, docs/plan-dsl.md): nothing else is checked until
# these are fixed.
version: 1
board: {studs: [16, 16]}
bricks:
  - {type: 2x4, at: [0, 0, 1], colour: red}
  - {type: 2x5, at: [2, 8, 1]}
  - {type: 2x4, at: [4, 4], rot: 45}
