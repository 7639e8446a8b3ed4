"""The mechanical systems being controlled."""
