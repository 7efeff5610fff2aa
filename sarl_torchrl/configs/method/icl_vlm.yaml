# @package _global_
# ICL-VLM (Steerable Policies): the VLM picks the next command every high_level_step base steps
# from the episode's history. Paper sim: every 40 steps of a 600-step task while SARL decides
# every 120 (1/3 of SARL's step); ours: 20, a third of SARL's 60-70. Nothing is trained.
method: icl_vlm
outer_policy:
  high_level_step: 20
