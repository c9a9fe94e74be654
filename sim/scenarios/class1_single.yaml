# Scenario class 1 (paper section 7.1.1): a single landmark, no obstacles.
# The target is the double-size landmark, visible from 7-8 m.
name: class1_single
class: 1
arena: {width: 8.0, height: 6.5}
target: 21
landmarks:
  - {code: 21, x: 6.8, y: 3.25, scale: 2.0, label_z: 0.60}
starts:
  - {x: 1.0, y: 3.25, theta: 0}
  - {x: 1.0, y: 1.0, theta: 20}
  - {x: 1.2, y: 5.5, theta: -25}
  - {x: 3.0, y: 0.8, theta: 35}
