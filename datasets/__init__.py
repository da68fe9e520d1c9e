"""twsbr.datasets"""
