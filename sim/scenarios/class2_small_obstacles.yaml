# Scenario class 2 (paper section 7.1.2): a single landmark and some small
# obstacles between the starts and the target. The obstacles are invisible to
# the camera and found only by bumping into them.
name: class2_small_obstacles
class: 2
arena: {width: 8.0, height: 6.5}
target: 21
landmarks:
  - {code: 21, x: 6.8, y: 3.25, scale: 2.0, label_z: 0.60}
obstacles:
  - {type: box, x: 3.6, y: 3.25, w: 0.40, h: 0.40}    # on the line from start 0
  - {type: box, x: 4.0, y: 2.0, w: 0.50, h: 0.30}     # on the line from start 1
  - {type: box, x: 4.2, y: 4.6, w: 0.30, h: 0.50}     # on the line from start 2
  - {type: box, x: 5.3, y: 2.6, w: 0.35, h: 0.35}
  - {type: box, x: 5.4, y: 3.9, w: 0.40, h: 0.30}
starts:
  - {x: 1.0, y: 3.25, theta: 0}
  - {x: 1.0, y: 1.0, theta: 20}
  - {x: 1.2, y: 5.5, theta: -25}
