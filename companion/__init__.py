"""Per-airframe flight companion: velocity-obstacle avoidance for PX4 formations (Wang & Hu)."""
