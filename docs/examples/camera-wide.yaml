# A wide-angle EiF camera: twice the shipped field of view (38.6 x 28.9 mm at the 25 mm
# peek height; the shipped one is fx = fy = 830 px). The bore's opening (0.4 x 0.46 of the
# frame's height) then shows two knobs two studs apart with 2.9 mm to spare, so the
# compiler peeks at a bridge's two supports as one spanning pair (docs/architecture.md,
# "Bridging and neighbouring knobs"). Try it:
#   eif-exec compile plans/bridge_two_studs.yaml --camera docs/examples/camera-wide.yaml
#   eif-exec run plans/bridge_two_studs.yaml --sim --camera docs/examples/camera-wide.yaml \
#       --calibration-error 1.5
intrinsics: {width: 640, height: 480, fx: 415.0, fy: 415.0}
peek_height_mm: 25.0
