"""ManiSkill3 <-> TorchRL: the env wrapper, SARL-Bench tasks and scripted skills."""
