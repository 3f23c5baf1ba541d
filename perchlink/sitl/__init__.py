"""perchlink.sitl"""
