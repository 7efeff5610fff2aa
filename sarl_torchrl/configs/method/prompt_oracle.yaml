# @package _global_
# Prompt oracle (sarl eval only): the task's hand-written sequence of atomic prompts.
method: prompt_oracle
