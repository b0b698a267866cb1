# The example study (hil/studies/example): a follower keeps 0.1 m behind a leader driving
# straight. No paper: it is the template a new study copies, and its 'none' controller is the
# negative control its convergence check must fail.
experiment: example_follow
study: example_follow
period_s: 0.1
duration_s: 8.0
seed: 1
robots:
  L: {role: leader, model: epuck1, initial: {x_m: 0.3, y_m: 0.0}}
  F: {role: follower, model: epuck1, initial: {x_m: 0.0, y_m: 0.0}}
follow:
  leader: L
  gap_m: 0.1
  gain_rad_s_per_m: 50.0
  leader_speed_rad_s: 2.0
  controllers: [proportional, none]
checks:
  converged_gap_error_m: 0.01
