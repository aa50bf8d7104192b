"""Example external policies for `rcp eval --policy` (docs/evaluate-your-own-policy.md)."""
