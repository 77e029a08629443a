# A stepped pyramid of 2x2 bricks: 16, 9, 4, 1. Each course is shifted by one stud, so every
# brick rests on four below it. order: auto builds it course by course in a serpentine.
version: 1
name: pyramid
order: auto
board: {studs: [16, 16]}
bricks:
  - repeat: 4
    offset: [0, 2, 0]
    items:
      - repeat: 4
        offset: [2, 0, 0]
        items: [{type: 2x2, at: [4, 4, 1], color: yellow}]
  - repeat: 3
    offset: [0, 2, 0]
    items:
      - repeat: 3
        offset: [2, 0, 0]
        items: [{type: 2x2, at: [5, 5, 2], color: orange}]
  - repeat: 2
    offset: [0, 2, 0]
    items:
      - repeat: 2
        offset: [2, 0, 0]
        items: [{type: 2x2, at: [6, 6, 3], color: red}]
  - {type: 2x2, at: [7, 7, 4], color: dark-red, id: apex}
