"""nurbsface.widgets"""
