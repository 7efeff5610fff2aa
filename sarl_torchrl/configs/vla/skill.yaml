# SkillVLA: grammar + grounding model + scripted skills (sarl_torchrl/vla/skill.py).
name: skill
_target_: sarl_torchrl.vla.skill.SkillVLA
action_noise: 0.0         # std of Gaussian noise on the pose part of each action
confusions: true          # false = exact grounding of two-object prompts
