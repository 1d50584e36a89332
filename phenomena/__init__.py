"""phenomena"""
