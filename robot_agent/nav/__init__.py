"""Navigation: grid A*, the route planner, coverage-driven routes and the path follower."""
