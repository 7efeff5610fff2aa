"""Composable run loops behind the `sarl` commands."""
