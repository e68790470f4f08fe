name: bd_coach
