name: d_coach
