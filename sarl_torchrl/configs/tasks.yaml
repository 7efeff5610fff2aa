# Per-task semantic-MDP settings. Horizons (base steps) come from the ManiSkill registration;
# high_level_step = base steps per decision, so the semantic horizon is horizon / high_level_step.
SARL-PlaceCubeOnPlate-v1:
  high_level_step: 60
SARL-HammerToPlateThenGrasp-v1:
  high_level_step: 70
SARL-RightPlateAndBin-v1:
  high_level_step: 60
SARL-LeftmostCubeToLargestPlate-v1:
  high_level_step: 70
SARL-StackTower-v1:
  high_level_step: 65
SARL-BothCubesInBin-v1:
  high_level_step: 60
