"""Path planning (docs/math.md section 7): Algorithm 4.1 and the general planners."""
