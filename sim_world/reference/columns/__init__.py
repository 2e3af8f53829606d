"""The reference planners as columns, each the fast path of its model's specification in sim_world/reference/."""
