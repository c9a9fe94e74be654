# qnav tune: the best of 33 evaluations (eval 21, score 0.9969; the defaults scored 0.9654), chosen among the 3 best and the defaults rechecked with 1 more trial(s) per start
# trained on gen_class1_seed1200_000, gen_class1_seed1200_001, gen_class1_seed1200_002, gen_class1_seed1200_003, gen_class2_seed4500_000, gen_class2_seed4500_001, gen_class2_seed4500_002, gen_class2_seed4500_003, gen_class2_seed4500_004, gen_class2_seed4500_005, gen_class2_seed4500_006, gen_class2_seed4500_007, gen_class3_seed3400_000, gen_class3_seed3400_001, gen_class3_seed3400_002, gen_class3_seed3400_003, gen_class3_seed3400_004, gen_class3_seed3400_005, gen_class4_seed9400_000, gen_class4_seed9400_001, gen_class4_seed9400_002, gen_class4_seed9400_003, gen_class4_seed9400_004, gen_class4_seed9400_005, gen_class4_seed9400_006, gen_class4_seed9400_007, gen_class4_seed9400_008, gen_class4_seed9400_009, gen_class4_seed9400_010, gen_class4_seed9400_011, gen_class4_seed9400_012, gen_class4_seed9400_013, 1 trial(s) per start, max time 300 s
# use with: qnav experiment SCENARIO... --params best.yaml
pilot:
  exp: 4.0
  max_dist_not_looking: 0.6543
rescuer:
  imprecision_threshold: 0.3042
  omega: 0.8358
risk_manager:
  gamma_a: 0.3581
  gamma_b: 2.433
  gamma_r: 0.6023
target_tracker:
  alpha: 1.782
  beta: 0.3391
  delta: 1.096
  kappa1: 0.7634
  kappa2: 0.2012
  phi: 0.3356
