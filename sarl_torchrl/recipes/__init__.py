"""The scripts behind `sarl train`, `sarl eval` and `sarl oracle`, and the parts and services they share."""
