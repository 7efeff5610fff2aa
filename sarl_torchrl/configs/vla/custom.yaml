# A VLA of your own, in one file: vla=custom vla._target_=my_pkg.my_vla.MyVLA (+vla.<arg>=... for its
# keyword arguments). See examples/pixel_push_vla.py and docs/vlas.md "Bring your own VLA".
name: custom
_target_: ???
