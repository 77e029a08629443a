# A wall 16 studs long and four courses high in running bond: every joint sits over the
# middle of a brick below, with 1x2 half bricks closing the even courses.
version: 1
name: wall
board: {studs: [24, 24]}
defaults: {color: red}
bricks:
  # odd courses: four 1x4
  - repeat: 2
    offset: [0, 0, 2]
    items:
      - {type: 1x4, at: [4, 4, 1]}
      - {type: 1x4, at: [4, 8, 1]}
      - {type: 1x4, at: [4, 12, 1]}
      - {type: 1x4, at: [4, 16, 1]}
      # even courses: half, three 1x4, half
      - {type: 1x2, at: [4, 4, 2], grasp: end}
      - {type: 1x4, at: [4, 6, 2]}
      - {type: 1x4, at: [4, 10, 2]}
      - {type: 1x4, at: [4, 14, 2]}
      - {type: 1x2, at: [4, 18, 2]}
