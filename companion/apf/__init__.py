"""The parts of the APF planner (companion.planner ties them together each tick)."""
