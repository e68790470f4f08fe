# A simulated teacher that corrects like a person with a joystick (KUKA tasks; training runs):
# teachers/person_like.py, envs/kuka/person_teacher.py, docs/kuka.md. The scripted controller is the
# strategy the person has in mind; corrections start only where the agent is clearly wrong,
# are held like a stick deflection and come at the thesis' rate P_h. Merged over train.yaml's
# teacher (its epsilon and oracle_action are not used by this teacher).
kind: person
alpha: 0.9               # P_h = alpha * exp(-tau * t): chance per step that a clearly wrong
tau: 1.5e-5              #   dimension is noticed and a correction starts (the thesis' schedule)
onset_threshold: 0.3     # a correction starts only where |a_strategy - a| > this (clearly wrong)
release_threshold: 0.1   # ... and is held until the agent is within this (after min_hold_steps)
min_hold_steps: 6        # a correction is held at least 6 steps = 0.3 s at 20 Hz
delay_steps: 0           # reaction delay: judge the step this many steps back
max_action: 1.0          # the strategy's speed, scaled so that no action component exceeds this
