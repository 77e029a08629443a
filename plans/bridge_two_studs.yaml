# A 1x3 bridging two 1x1 pillars two studs apart: its supports are single knobs. With the
# shipped camera the peek servos on each support in turn and combines the two; with a
# camera that sees both at once (docs/examples/camera-wide.yaml) it peeks at them as one
# spanning pair.
version: 1
name: bridge-two-studs
board: {studs: [16, 16], pose: {x_mm: 300.0}}
stock: {studs: [16, 16], pose: {y_mm: -200.0}}
bricks:
  - {id: left, type: 1x1, at: [4, 4, 1]}
  - {id: right, type: 1x1, at: [4, 6, 1]}
  - {id: span, type: 1x3, at: [4, 4, 2]}
