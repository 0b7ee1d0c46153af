"""The truth simulator: a detailed rigid-body flight with wheels, control and sensors. It may use
estimator.astro and estimator.environment, never the estimator's models or estimators, so tests
against it measure something.
"""
