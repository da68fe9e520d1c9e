"""twsbr.firmware"""
