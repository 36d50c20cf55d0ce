"""The feature-relevance study (Ramon-Vigo et al.): a visitor's button, features f1-f6,
AdaBoost with decision stumps. `protocol` collects, `visitor` presses, `features` and
`labels` make the samples, `analysis` learns and tabulates."""
