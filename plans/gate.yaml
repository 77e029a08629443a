# Two pillars included from parts/pillar.yaml, a beam across them, and a repeated parapet.
version: 1
name: gate
board: {studs: [24, 24]}
bricks:
  - {include: parts/pillar.yaml, offset: [4, 8, 0], prefix: left-}
  - {include: parts/pillar.yaml, offset: [10, 8, 0], prefix: right-}
  - {id: beam, type: 2x8, at: [4, 8, 4], rot: 90, color: gray}
  - repeat: 3
    offset: [3, 0, 0]
    items: [{type: 1x2, at: [4, 8, 5], rot: 90, color: white}]
