# The thesis' simulated teacher (section 4.1.5; training runs): its settings are train.yaml's
# teacher block (alpha, tau, epsilon, oracle_action). Selecting it changes nothing; it is here
# so that teacher=simulated and teacher=person read alike.
kind: simulated
