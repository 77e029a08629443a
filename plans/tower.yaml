# A tower of six 2x4 bricks, each turned against the one below.
version: 1
name: tower
description: Six 2x4 bricks stacked, alternating rot 0 and rot 90 over a 2x2 core.
board: {studs: [16, 16]}
bricks:
  - {type: 2x4, at: [6, 5, 1]}
  - {type: 2x4, at: [5, 6, 2], rot: 90}
  - {type: 2x4, at: [6, 5, 3]}
  - {type: 2x4, at: [5, 6, 4], rot: 90}
  - {type: 2x4, at: [6, 5, 5]}
  - {type: 2x4, at: [5, 6, 6], rot: 90, id: top}
