# A person with a gamepad (pygame's joystick module; hot-plug supported).
kind: gamepad
dead_zone: 0.25      # stick deflections up to this magnitude give no correction
# null: the task family's default map (left stick and d-pad for the table axes;
# Meta-World adds the right stick's y axis for height and buttons 0/1 for the
# gripper). Or lists of bindings:
#   axes: [{axis: 0, dim: 0, sign: -1}, ...]      h[dim] = sign * sign(value)
#   hats: [{hat: 0, component: 0, dim: 0, sign: -1}, ...]
#   buttons: [{button: 0, dim: 3, sign: 1}, ...]
axes: null
hats: null
buttons: null
pause_button: 7      # "start" on an Xbox-style pad under SDL
restart_button: 6    # "back"
