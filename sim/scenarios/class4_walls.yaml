# Scenario class 4 (paper section 7.1.4): ten landmarks plus the target and
# long invisible walls between landmarks 8-11-14 that block the shortest path
# from every start to the target, plus a second wall between 15 and 16 that
# the robot may meet after going round the first one.
name: class4_walls
class: 4
arena: {width: 8.0, height: 6.5}
target: 21
landmarks:
  - {code: 21, x: 7.20, y: 3.40, scale: 2.0, label_z: 1.00}   # target
  - {code: 4,  x: 1.90, y: 0.80}
  - {code: 7,  x: 2.50, y: 3.60}
  - {code: 8,  x: 3.45, y: 1.45}
  - {code: 11, x: 4.30, y: 3.40}
  - {code: 14, x: 3.50, y: 5.10}
  - {code: 15, x: 5.70, y: 2.20}
  - {code: 16, x: 5.80, y: 4.20}
  - {code: 19, x: 6.70, y: 0.50}
  - {code: 22, x: 6.60, y: 5.70}
  - {code: 24, x: 1.90, y: 5.60}
obstacles:
  - {type: wall, between: [8, 11]}
  - {type: wall, between: [11, 14]}
  - {type: wall, between: [15, 16]}
starts:
  - {x: 1.0, y: 1.3, theta: 19}
  - {x: 0.8, y: 2.4, theta: 9}
  - {x: 1.0, y: 4.7, theta: -12}
