"""Reading a certificate back: schema, digests, internal consistency, recomputation and
fresh points (`certify verify`).
"""
