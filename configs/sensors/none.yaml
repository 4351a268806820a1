# @package policy
# No new sensors (plain SmolVLA recipes).
{}
