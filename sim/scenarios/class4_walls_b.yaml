# Scenario class 4, second layout: a bent barrier of walls between landmarks
# 5-9-13 in front of the target, open only past its ends, and a short
# free-standing wall near the starts that the Pilot must go round.
name: class4_walls_b
class: 4
arena: {width: 8.0, height: 6.5}
target: 30
landmarks:
  - {code: 30, x: 6.90, y: 4.90, scale: 2.0, label_z: 0.95}   # target
  - {code: 1,  x: 1.70, y: 3.45}
  - {code: 3,  x: 2.60, y: 1.10}
  - {code: 5,  x: 4.40, y: 5.50}
  - {code: 9,  x: 5.40, y: 3.30}
  - {code: 13, x: 6.70, y: 2.60}
  - {code: 17, x: 3.50, y: 4.10}
  - {code: 18, x: 5.50, y: 1.45}
  - {code: 20, x: 2.05, y: 5.55}
  - {code: 23, x: 7.30, y: 0.90}
  - {code: 27, x: 3.60, y: 2.60}
obstacles:
  - {type: wall, between: [5, 9]}
  - {type: wall, between: [9, 13]}
  - {type: wall, x1: 1.8, y1: 1.2, x2: 2.4, y2: 2.0}
starts:
  - {x: 1.0, y: 1.0, theta: 35}
  - {x: 4.4, y: 0.7, theta: 60}
  - {x: 0.8, y: 4.2, theta: 5}
