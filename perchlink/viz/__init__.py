"""perchlink.viz"""
