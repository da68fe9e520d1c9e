"""twsbr.sysid"""
