# @package policy
# No FuSe encoder sizes (plain SmolVLA recipes).
{}
