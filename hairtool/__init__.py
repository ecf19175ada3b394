"""hairtool: a headless asset-pipeline tool for hair (USD guides -> bake -> final hair -> preview)."""

__version__ = "0.1.0"
