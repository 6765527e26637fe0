"""Model identification from recorded runs: the parameter menu, the recorded data,
the replay of the recorded valve commands through the plant, and the bounded least-squares fit."""
