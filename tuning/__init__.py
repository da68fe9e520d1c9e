"""twsbr.tuning"""
