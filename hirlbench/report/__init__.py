"""Reports: the leaderboard (grouping, scoring, rendering, figures), the learner x teacher
matrix and the statistics under both."""
