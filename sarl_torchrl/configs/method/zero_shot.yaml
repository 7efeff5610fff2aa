# @package _global_
# Zero-shot: the task instruction at every decision (SARL's high-level step). Nothing is trained.
method: zero_shot
