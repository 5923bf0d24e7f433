"""The certificate's files: the JSON writer and its schema and digests, the report renderer,
the terminal summary and the figures.
"""
