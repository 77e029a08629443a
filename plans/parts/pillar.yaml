# A pillar of three 2x2 bricks: a part for other plans to include (and a plan of its own).
version: 1
name: pillar
defaults: {color: blue}
bricks:
  - repeat: 3
    offset: [0, 0, 1]
    items: [{id: p, type: 2x2, at: [0, 0, 1]}]
