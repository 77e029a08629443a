# A small house, 12 x 8 studs and four courses high, with a door opening in the front wall
# bridged by a lintel. Walls are one stud thick; the corners interlock course by course.
version: 1
name: house
description: Four courses of 1-wide bricks with a 4-stud door in the front wall.
board:
  studs: [32, 32]
  pose: {x_mm: 250.0, y_mm: 100.0, z_mm: 0.0}
stock:
  studs: [32, 32]
  pose: {x_mm: 250.0, y_mm: -200.0, z_mm: 0.0}
defaults: {color: white}
bricks:
  # course 1: front wall with the door at x 14..17, back wall, side walls inside the corners
  - {id: front-1a, type: 1x4, at: [10, 12, 1], rot: 90}
  - {id: front-1b, type: 1x4, at: [18, 12, 1], rot: 90}
  - {id: back-1a, type: 1x4, at: [10, 19, 1], rot: 90}
  - {id: back-1b, type: 1x4, at: [14, 19, 1], rot: 90}
  - {id: back-1c, type: 1x4, at: [18, 19, 1], rot: 90}
  - {id: left-1, type: 1x6, at: [10, 13, 1]}
  - {id: right-1, type: 1x6, at: [21, 13, 1]}
  # course 2: the side walls run through the corners; the door stays open
  - {id: left-2, type: 1x8, at: [10, 12, 2]}
  - {id: right-2, type: 1x8, at: [21, 12, 2]}
  - {id: front-2a, type: 1x3, at: [11, 12, 2], rot: 90}
  - {id: front-2b, type: 1x3, at: [18, 12, 2], rot: 90}
  - {id: back-2a, type: 1x6, at: [11, 19, 2], rot: 90}
  - {id: back-2b, type: 1x4, at: [17, 19, 2], rot: 90}
  # course 3: as course 1
  - {id: front-3a, type: 1x4, at: [10, 12, 3], rot: 90}
  - {id: front-3b, type: 1x4, at: [18, 12, 3], rot: 90}
  - {id: back-3a, type: 1x4, at: [10, 19, 3], rot: 90}
  - {id: back-3b, type: 1x4, at: [14, 19, 3], rot: 90}
  - {id: back-3c, type: 1x4, at: [18, 19, 3], rot: 90}
  - {id: left-3, type: 1x6, at: [10, 13, 3]}
  - {id: right-3, type: 1x6, at: [21, 13, 3]}
  # course 4: the lintel spans the door, resting on the front wall either side
  - {id: left-4, type: 1x8, at: [10, 12, 4]}
  - {id: right-4, type: 1x8, at: [21, 12, 4]}
  - {id: lintel, type: 1x6, at: [11, 12, 4], rot: 90, color: red}
  - {id: front-4b, type: 1x4, at: [17, 12, 4], rot: 90}
  - {id: back-4a, type: 1x6, at: [11, 19, 4], rot: 90}
  - {id: back-4b, type: 1x4, at: [17, 19, 4], rot: 90}
