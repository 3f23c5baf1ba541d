"""perchlink.simulation"""
