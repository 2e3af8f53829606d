"""What an observer reads of the robots' signed state, to hold their reports against it: the check
(state.py) and each model's reader of its messages and reports (a module per model, found through the
model's `Parts.signed_state`)."""
