"""Assembly of the RCCM conditions: the network-independent system terms and the batched
blocks (Ccm, R1, R2, C1, C2, C3).
"""
