"""Teacher models: cross-fitted protocols and their scores, tuning, compilation (the forest
kernel), model files, and deployment of a fitted model as a runtime teacher."""
