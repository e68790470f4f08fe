# A person at the keyboard of the teaching window (see docs/teaching.md for the key map).
kind: keyboard
# null: the task family's default map (arrows/WASD for the table axes, R/F for
# Meta-World's height, Q/E for its gripper). Or a list of bindings, e.g.
#   keys: [{keys: [LEFT, a], dim: 0, sign: 1, label: left}, ...]
# with key names as pygame spells its constants without "K_".
keys: null
