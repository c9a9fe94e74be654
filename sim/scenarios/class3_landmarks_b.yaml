# Scenario class 3, second layout: ten landmarks plus a raised target in the
# upper right corner, starts in the lower left, boxes across the diagonal.
name: class3_landmarks_b
class: 3
arena: {width: 8.0, height: 6.5}
target: 7
landmarks:
  - {code: 7,  x: 6.60, y: 5.40, scale: 2.0, label_z: 0.95}   # target
  - {code: 2,  x: 1.65, y: 2.25}
  - {code: 4,  x: 3.70, y: 0.75}
  - {code: 11, x: 3.00, y: 3.65}
  - {code: 14, x: 3.95, y: 2.10}                              # in the line of sight from start 1
  - {code: 15, x: 1.35, y: 4.40}
  - {code: 19, x: 5.60, y: 1.40}
  - {code: 22, x: 4.75, y: 4.80}                              # in the line of sight from start 2
  - {code: 24, x: 5.70, y: 3.30}
  - {code: 26, x: 3.10, y: 5.50}
  - {code: 28, x: 7.05, y: 3.00}
starts:
  - {x: 1.0, y: 0.8, theta: 35}
  - {x: 2.6, y: 0.6, theta: 45}
  - {x: 0.8, y: 3.4, theta: 10}
