"""What every run is made of, below the learners: the environment from a config (`environment`), the episode
recorder (`recorder`), the greedy evaluation (`greedy`), the measures (`metrics`, `survival`), epsilon schedules
(`schedules`), checkpoints (`checkpoint`, `snapshot`), interrupts and progress lines, and whole-file writes
(`files`)."""
