"""placeholder"""
def literal_pair_stability(*a, **k):
    raise NotImplementedError
