# ReplayVLM: answers from an earlier run's vlm_transcript.jsonl, offline and exactly (sarl_torchrl/vlm/replay.py).
name: replay
_target_: sarl_torchrl.vlm.replay.ReplayVLM
transcript: null                     # PATH of the recorded <out>/vlm_transcript.jsonl (required)
gripper_reading: true                # the recording sent the gripper reading (ChatVLM's default; false for older transcripts)
