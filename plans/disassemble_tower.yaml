# Take the tower of tower.yaml apart, top-down, putting the bricks into stock.
version: 1
name: disassemble-tower
mode: disassemble
board: {studs: [16, 16]}
existing:
  - {type: 2x4, at: [6, 5, 1]}
  - {type: 2x4, at: [5, 6, 2], rot: 90}
  - {type: 2x4, at: [6, 5, 3]}
  - {type: 2x4, at: [5, 6, 4], rot: 90}
  - {type: 2x4, at: [6, 5, 5]}
  - {type: 2x4, at: [5, 6, 6], rot: 90}
