"""Networks and their training: the shape network and its compiled predictor, the ANN/PINN losses and
training loop, the N_d x noise sweep, metrics, and Sec. V's pretraining and fine-tuning. Builds on
model, solve and data."""
