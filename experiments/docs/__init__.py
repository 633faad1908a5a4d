"""Documents built from the committed results: the README's tables and demo.ipynb."""
