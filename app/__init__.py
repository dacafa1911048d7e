"""nurbsface.app"""
