"""The bottom layer, read by every other: the experiment config's schema and loader (`schema`), the SB3
sections (`sections`), the registries of names a config may use (`registry`), the learner table (`learners`),
held-out maps (`evaluation`), input limits (`limits`) and the one-line user errors (`errors`)."""
