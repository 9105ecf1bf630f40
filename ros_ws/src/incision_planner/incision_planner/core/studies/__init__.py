"""The studies of a plan, by kind: uncertainty (registration error, organ shift), weight sensitivity, base placement."""
