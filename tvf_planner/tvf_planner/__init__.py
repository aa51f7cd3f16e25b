"""GCTN and visual-foresight tree search; datasets, training and evaluation."""
