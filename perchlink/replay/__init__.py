"""perchlink.replay"""
