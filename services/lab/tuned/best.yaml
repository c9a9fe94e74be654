# qnav tune: the best of 209 evaluations (eval 128, score 0.9889; the defaults scored 0.8301), chosen among the 5 best rechecked with 2 more trial(s) per start
# trained on class3_landmarks, class4_walls, 1 trial(s) per start, max time 300 s
# use with: qnav experiment SCENARIO... --params best.yaml
pilot:
  exp: 2.357
  max_dist_not_looking: 1.093
rescuer:
  imprecision_threshold: 0.5905
  omega: 0.8365
risk_manager:
  gamma_a: 0.4258
  gamma_b: 0.9889
  gamma_r: 0.5725
target_tracker:
  alpha: 4.644
  beta: 0.5511
  delta: 1.065
  kappa1: 0.7714
  kappa2: 0.2365
  phi: 0.6321
