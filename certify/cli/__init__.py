"""The command-line front end: `python -m certify VERB`, one module per verb that parses its
flags and calls a library function.
"""
