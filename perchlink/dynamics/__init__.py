"""perchlink.dynamics"""
