"""twsbr.fuzzy"""
